"""Refusals that say what they refuse: the closest known key suggested inside a tagged union, the
underscore rule of the suggestion, a plant step's time, and a vehicle file written
from a source text with quotes in it."""
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import vehicle as V
from vehicle.scenarios import ScenarioFileError, load_scenario
from vehicle.schemas import suggest

SCENARIOS = Path(str(resources.files("latstab_data"))) / "scenarios"


def _refusal(tmp_path, name: str, old: str, new: str) -> str:
    text = (SCENARIOS / f"{name}.toml").read_text()
    assert old in text
    f = tmp_path / "s.toml"
    f.write_text(text.replace(old, new, 1))
    with pytest.raises(ScenarioFileError) as err:
        load_scenario(f)
    return str(err.value)


def test_a_misspelled_oval_key_is_matched_among_the_ovals_keys(tmp_path):
    """The reference is a tagged union: its kind picks the member whose keys are suggested."""
    msg = _refusal(tmp_path, "oval_45", 'kind = "oval"', 'kind = "oval"\nbank_trun = 0.3')
    assert "'reference.bank_trun'" in msg and "did you mean 'bank_turn'" in msg, msg


def test_a_key_that_differs_only_in_its_underscores_is_the_suggestion():
    """'Cal_phaf' is C_alpha_f without its underscores and one placed elsewhere; by spelling alone
    'Calphafx' is closer."""
    assert suggest("Cal_phaf", ["Calphafx", "C_alpha_f"]) == " (did you mean 'C_alpha_f'?)"
    assert suggest("calphafx", ["Calphafx", "C_alpha_f"]) == " (did you mean 'Calphafx'?)"
    assert suggest("zzz", ["Calphafx", "C_alpha_f"]) == ""


@pytest.mark.parametrize("dt", [0.0, -0.05, float("nan")])
def test_a_plant_step_needs_a_positive_time(dallara, dt):
    plant = V.Plant(dallara, V.make_tire(dallara))
    x = plant.state_vector(u=50.0)
    with pytest.raises(ValueError, match=f"dt must be a positive time in s, got {dt!r}"):
        plant.step(x, np.zeros(8), dt)


def test_a_vehicle_file_from_a_quoted_source_is_valid_toml(monkeypatch):
    """A parameter's source text with double quotes in it is written with single quotes, and the
    file reads back with every value and source."""
    import vehicle.commonroad_vehicle as cv
    real = cv.commonroad_entries

    def quoted(vehicle):
        e = dict(real(vehicle))
        value, unit, _ = e["m"]
        e["m"] = (value, unit, 'CommonRoad "parameters_vehicle2" m')
        return e
    monkeypatch.setattr(cv, "commonroad_entries", quoted)
    doc = tomllib.loads(cv.commonroad_vehicle_toml("bmw_320i"))
    assert doc["m"]["source"] == "CommonRoad 'parameters_vehicle2' m"
    assert doc["m"]["value"] == real("bmw_320i")["m"][0]


@pytest.mark.parametrize("value, shown", [("true", "True"), ('"0.02"', "'0.02'")])
def test_a_plant_option_of_the_wrong_type_is_refused(tmp_path, value, shown):
    """A boolean is not a gain (True would pass the range check as 1), nor is a string."""
    msg = _refusal(tmp_path, "bmw_double_lane_change", 'vehicle = "bmw_320i"', f'vehicle = "bmw_320i"\nspeed_gain = {value}')
    assert msg.endswith(f"field 'plant.speed_gain': must be float, got {shown}"), msg


def test_a_vehicle_file_without_heights_says_it_gave_none(tmp_path):
    """Two of h_cg, h_s and h_ra are needed; a file with none of them is told so, by name."""
    import re
    src = (Path(str(resources.files("latstab_data"))) / "vehicles" / "dallara_av21.toml").read_text()
    text = re.sub(r"^(h_ra|h_s|h_cg) .*\n", "", src, flags=re.M)
    f = tmp_path / "v.toml"
    f.write_text(text)
    with pytest.raises(V.VehicleFileError, match=r"give exactly two of h_cg, h_s, h_ra \(got none\)"):
        V.load_vehicle(f)


def test_one_axle_stiffness_alone_is_refused_naming_the_file(tmp_path):
    import re
    src = (Path(str(resources.files("latstab_data"))) / "vehicles" / "commonroad_bmw_320i.toml").read_text()
    f = tmp_path / "v.toml"
    f.write_text(re.sub(r"^C_alpha_r .*\n", "", src, flags=re.M))
    with pytest.raises(V.VehicleFileError) as err:
        V.load_vehicle(f)
    assert str(err.value) == f"{f}: field 'C_alpha_f': give both C_alpha_f and C_alpha_r (per axle), or neither"
