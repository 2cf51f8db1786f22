"""Every refusal names the file, the field and the reason exactly, and the accepting branches of the
file parsers do what the file says: a user's plant kind, the Python-float plant, a vehicle path
without a suffix, a plant tire, an actuator's lag, the start trim, a bank change re-laying the line.

The exact fields and texts here are the parsers' contract with a user reading the message (and with
scripts that catch the errors by ``key``), written down independently of the code."""
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from vehicle.params import VehicleFileError, load_vehicle, parse_vehicle
from vehicle.scenarios import ScenarioFileError, load_scenario, parse_plant, parse_scenario
from vehicle.schemas import QUANTITIES

DATA = Path(str(resources.files("latstab_data")))


def _doc(name: str) -> dict:
    return tomllib.loads((DATA / "scenarios" / f"{name}.toml").read_text())


def _refuse(doc: dict, path) -> ScenarioFileError:
    with pytest.raises(ScenarioFileError) as err:
        parse_scenario(doc, path)
    return err.value


# --- scenario files ---------------------------------------------------------------------------


def test_bad_vehicle_changes_name_the_scenario_file(tmp_path):
    doc = _doc("dallara_overtake_nominal")
    m = load_vehicle("dallara_av21").m
    doc["vehicle_changes"] = {"m_s": m + 1.0}          # in its range, but above the total mass
    f = tmp_path / "s.toml"
    exc = _refuse(doc, f)
    assert (exc.path, exc.key) == (str(f), "vehicle_changes")
    assert exc.reason == f"sprung mass {m + 1.0} kg must be below the total mass {m} kg"


def test_weight_lists_of_the_wrong_length_name_their_key_and_file(tmp_path):
    f = tmp_path / "s.toml"
    doc = _doc("dallara_overtake_nominal")
    doc["controller"]["Q"] = [1.0, 2.0]
    exc = _refuse(doc, f)
    assert (exc.path, exc.key) == (str(f), "controller.Q")
    assert exc.reason == "has 2 weights but the model has 6 states"
    doc = _doc("dallara_overtake_nominal")
    doc["controller"]["P"] = [1.0, 2.0, 3.0]
    exc = _refuse(doc, f)
    assert (exc.path, exc.key, exc.reason) == (str(f), "controller.P", "has 3 weights but the model has 6 states")


@pytest.mark.parametrize("ref, reason", [
    ({"kind": "checkpoints", "checkpoints": [[50.0, 1.0]]}, "checkpoints need a VHS vehicle"),
    ({"kind": "oval"}, "the oval needs a VHS vehicle"),
])
def test_a_track_reference_on_the_ev_is_refused_by_kind(tmp_path, ref, reason):
    doc = _doc("ev_torque_vectoring_limit")
    doc["reference"] = ref
    f = tmp_path / "s.toml"
    exc = _refuse(doc, f)
    assert (exc.path, exc.key, exc.reason) == (str(f), "reference.kind", reason)


def test_a_path_style_the_model_cannot_follow_names_the_model(tmp_path):
    doc = _doc("dallara_overtake_nominal")
    doc["reference"]["path"] = "paper"
    exc = _refuse(doc, tmp_path / "s.toml")
    assert exc.key == "reference.path"
    assert exc.reason == "with the path-tracking model must be one of ('smooth', 'lines'), got 'paper'"


def test_a_plant_tire_given_twice_is_refused_and_once_is_the_plants(tmp_path):
    doc = _doc("dallara_overtake_nominal")
    doc["plant"] = {"kind": "latstab", "tire": "pacejka"}
    sc = parse_scenario(doc, tmp_path / "s.toml")
    assert sc.plant_tire == "pacejka" and "tire" not in sc.plant
    doc["run"]["plant_tire"] = "linear"
    exc = _refuse(doc, tmp_path / "s.toml")
    assert (exc.key, exc.reason) == ("plant.tire", "given twice (also as run.plant_tire)")


def test_commonroad_plants_take_a_flat_road_and_a_steer_only(tmp_path):
    """A CommonRoad plant runs on the shipped flat VHS scenarios and on the 0.6 g curve (an oval without
    bank); a bank, a banked oval or a controller commanding wheel torques is refused (each alone), the
    reason named."""
    f = tmp_path / "s.toml"
    assert parse_scenario(_doc("bmw_double_lane_change"), f).plant["kind"] == "commonroad-mb"
    curve = _doc("bmw_curve_06g")
    curve["plant"] = {"kind": "commonroad-mb"}
    assert parse_scenario(curve, f).reference["kind"] == "oval"
    doc = _doc("ev_torque_vectoring_limit")
    doc["plant"] = {"kind": "commonroad-mb"}
    exc = _refuse(doc, f)
    assert exc.key == "plant.kind" and "front steer only" in exc.reason and "torque_fl" in exc.reason
    banked = _doc("bmw_double_lane_change")
    banked["run"]["bank"] = 0.1
    oval = _doc("oval_45")
    oval["plant"] = {"kind": "commonroad-std"}
    for bad in (banked, oval):
        exc = _refuse(bad, f)
        assert exc.key == "plant.kind" and "has no road bank: it needs a flat road" in exc.reason


def test_actuator_lags_and_the_start_trim_are_the_files(tmp_path):
    doc = _doc("dallara_overtake_nominal")
    doc["actuators"] = {"torque_time_constant": 0.05, "steer_time_constant": 0.03}
    doc.setdefault("initial", {})["trim"] = False
    sc = parse_scenario(doc, tmp_path / "s.toml")
    assert sc.actuators.torque_time_constant == 0.05 and sc.actuators.steer_time_constant == 0.03
    assert sc.start_trim is False
    doc["initial"]["trim"] = True
    assert parse_scenario(doc, tmp_path / "s.toml").start_trim is True


def test_a_vehicle_path_without_a_suffix_is_from_the_scenarios_folder(tmp_path):
    """'cars/av21' has a slash: it is a path beside the scenario file, not a shipped name."""
    (tmp_path / "cars").mkdir()
    (tmp_path / "cars" / "av21").write_text((DATA / "vehicles" / "dallara_av21.toml").read_text())
    doc = _doc("dallara_overtake_nominal")
    doc["vehicle"] = "cars/av21"
    sc = parse_scenario(doc, tmp_path / "s.toml")
    assert Path(sc.vehicle.path) == tmp_path / "cars" / "av21"


def test_a_new_bank_relays_the_smooth_line_and_the_oval_refuses_one():
    sc = load_scenario("dallara_overtake_nominal")
    assert sc.reference["track"].bank(0.0) == 0.0
    banked = sc.replace(bank=0.2)
    assert banked.reference["track"].bank(0.0) == 0.2 and banked.bank == 0.2
    assert sc.replace(bank=0.0).reference["track"] is sc.reference["track"]
    with pytest.raises(ValueError, match="the oval sets its own bank"):
        load_scenario("oval_45").replace(bank=0.1)


# --- plant tables -----------------------------------------------------------------------------


def test_plant_kinds_accepted_as_written():
    assert parse_plant({"kind": "latstab-python"}, "f.toml") == {"kind": "latstab", "engine": "python"}
    assert parse_plant({"kind": "my_pkg.plants:Car", "options": {"a": 1}}, "f.toml") == \
        {"kind": "my_pkg.plants:Car", "options": {"a": 1}}
    assert parse_plant("commonroad-st", "f.toml") == {"kind": "commonroad-st"}


@pytest.mark.parametrize("table, key, reason", [
    ({"kind": 3}, "plant.kind", "must be a string, got 3"),
    ({"kind": "my_pkg:"}, "plant.kind", "a user's plant is 'module:attr', got 'my_pkg:'"),
    ({"kind": "latstab-python", "engine": "casadi"}, "plant.engine", "kind 'latstab-python' already sets the engine"),
    ({"kind": "m:C", "options": 3}, "plant.options", "must be a table of keyword arguments"),
])
def test_plant_table_refusals_name_file_key_and_reason(table, key, reason):
    with pytest.raises(ScenarioFileError) as err:
        parse_plant(table, "dir/f.toml")
    assert (err.value.path, err.value.key, err.value.reason) == ("dir/f.toml", key, reason)


# --- vehicle files ----------------------------------------------------------------------------


def _vehicle_doc() -> dict:
    return tomllib.loads((DATA / "vehicles" / "dallara_av21.toml").read_text())


def test_a_vehicle_description_must_be_text():
    doc = _vehicle_doc()
    doc["description"] = 3
    with pytest.raises(VehicleFileError) as err:
        parse_vehicle(doc, "v.toml")
    assert (err.value.path, err.value.key, err.value.reason) == ("v.toml", "description", "must be a string")


def test_the_magic_formula_curvature_is_optional():
    doc = _vehicle_doc()
    del doc["pacejka_E"]
    vp = parse_vehicle(doc, "v.toml")
    assert vp.pacejka_E == -0.5            # VehicleParams' documented default


def test_the_roll_stiffness_from_springs_says_so_for_both_terms():
    vp = load_vehicle("dallara_av21")
    for key in ("k_phi", "c_phi"):
        assert vp.sources[key] == "derived: k_s l_s^2/2, b_s l_s^2/2 (MODEL_NOTES 2)", key


def test_a_changed_vehicle_out_of_range_names_the_vehicle_file():
    vp = load_vehicle("dallara_av21")
    with pytest.raises(VehicleFileError) as err:
        vp.replace(h_ra=-1.0)
    assert (err.value.path, err.value.key) == (vp.path, "h_ra") and vp.path.endswith("dallara_av21.toml")


@pytest.mark.parametrize("key", ["lambda_max", "alpha_max", "pacejka_E"])
def test_an_open_upper_bound_refuses_the_bound_itself(key):
    q = QUANTITIES[key]
    assert q.hi_open
    assert q.check(q.hi) == f"{q.what} must be in {'(' if q.lo_open else '['}{q.lo:g}, {q.hi:g}) {q.unit}, got {q.hi:g}"
    assert q.check(math.nextafter(q.hi, -math.inf)) == ""


def test_a_terminal_weight_list_is_a_list_of_numbers(ev):
    from vehicle.problem import SettingsError, paper_settings
    s = paper_settings(ev, P=[2.0] * 8)
    assert list(s.P) == [2.0] * 8
    with pytest.raises(SettingsError, match="finite non-negative weights"):
        paper_settings(ev, P=[[2.0] * 8])


# --- the checkpoint line ----------------------------------------------------------------------


def test_the_checkpoint_line_defaults_are_a_quarter_metre_and_2000_m_past_the_last_point():
    """Sampled every 0.25 m in x from the start to 2000 m beyond the last checkpoint, at the bank given."""
    from vehicle.track import CheckpointPath
    line = CheckpointPath([(100.0, 0.0)], bank=0.07)
    assert np.allclose(np.diff(line._x), 0.25)
    assert line._x[0] == 0.0 and line._x[-1] == pytest.approx(2100.0, abs=1e-9)
    assert line.length == pytest.approx(2100.0, abs=1e-9)      # a straight line: arc length is x
    assert line.bank(50.0) == 0.07 and isinstance(line.bank(0.0), float)


@pytest.mark.parametrize("key, value, reason", [
    ("nmpc_order", 7, "less than or equal to 6"),
    ("nmpc_elements", 0, "greater than or equal to 1"),
    ("nmpc_defect_tol", -1e-4, "greater than or equal to 0"),
    ("nmpc_transcription", "euler", "'collocation' or 'rk4'"),
])
def test_nmpc_transcription_settings_out_of_range_name_their_key(tmp_path, key, value, reason):
    """The NMPC's grid and defect tolerance from a scenario file: a value out of range names the file, the
    key and the bound; values in range reach the settings."""
    f = tmp_path / "s.toml"
    doc = _doc("dallara_overtake_nominal")
    doc["controller"][key] = value
    exc = _refuse(doc, f)
    assert (exc.path, exc.key) == (str(f), f"controller.{key}")
    assert reason in exc.reason
    doc = _doc("dallara_overtake_nominal")
    doc["controller"].update(nmpc_order=3, nmpc_elements=2, nmpc_defect_tol=1e-5, nmpc_transcription="rk4")
    s = parse_scenario(doc, f).settings
    assert (s.nmpc_order, s.nmpc_elements, s.nmpc_defect_tol, s.nmpc_transcription) == (3, 2, 1e-5, "rk4")
