"""Vehicle files: shipped ones load, bad fields fail naming file, key and reason."""
import math
import re
from importlib import resources
import shutil
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

import vehicle as V
from vehicle.params import _NUMERIC_FIELDS
from vehicle.schemas import QUANTITIES

DATA = Path(str(resources.files("latstab_data"))) / "vehicles"


def _write_variant(tmp_path, name, pattern, replacement):
    text = (DATA / f"{name}.toml").read_text()
    new, count = re.subn(pattern, replacement, text, count=1, flags=re.M)
    assert count == 1, pattern
    path = tmp_path / "custom.toml"
    path.write_text(new)
    return path


def test_shipped_vehicles_load_with_derived_values(ev, dallara):
    assert V.shipped_vehicles() == ["commonroad_bmw_320i", "dallara_av21", "general_ev"]
    assert ev.m == pytest.approx(ev.m_s + 270.0)
    assert ev.h_R == pytest.approx(0.15)
    assert ev.wheelbase == pytest.approx(2.95)
    # Dallara: m_s from unsprung masses, I_O = I_xx,cg + m_s h_s^2, k_phi = k_s l_s^2/2
    assert dallara.m_s == pytest.approx(803.182 - 2 * 29.5 - 2 * 36)
    assert dallara.I_xx_roll == pytest.approx(200 + dallara.m_s * 0.01)
    assert dallara.k_phi == pytest.approx(5000.0) and dallara.c_phi == pytest.approx(500.0)
    for p in (ev, dallara):
        assert all(p.sources.get(k) for k in _NUMERIC_FIELDS if k in p.sources)


def test_user_file_anywhere_loads_the_same(tmp_path, dallara):
    path = tmp_path / "deep" / "mycar.toml"
    path.parent.mkdir()
    shutil.copy(DATA / "dallara_av21.toml", path)
    assert V.load_vehicle(path) == dallara
    assert V.load_vehicle(str(path)).path == str(path)


@pytest.mark.parametrize("pattern, replacement, key, reason", [
    (r"^m_s .*$", "", "m_s", "missing"),
    (r"^C_alpha ", "C_alfa ", "C_alfa", "unknown field"),
    (r"^l_f *= \{ value = [0-9.]+", "l_f = { value = nan", "l_f", "finite"),
    (r"^m_s *= \{ value = [0-9.]+", "m_s = { value = 900.0", "m_s", "below the total mass"),
    (r'^I_zz *= \{ value = ([0-9.]+), unit = "kg m\^2"', r'I_zz = { value = \1, unit = "kg m2"', "I_zz.unit", "must be 'kg m^2'"),
    (r"^mu_y *= \{ value = [0-9.]+", "mu_y = { value = -1.0", "mu_y", "friction"),
    (r"^k_s *= \{ value = [0-9.]+", "k_s = { value = 1000.0", "k_phi", "roll over"),
    (r'^h_ra *= \{ value = [0-9.]+', 'h_cg = { value = 0.30', "h_s", None),   # h_cg + h_s: fine
    (r'^h_ra *= \{ value = [0-9.]+', 'h_cg = { value = 0.10', "h_s", "below the ground"),
    (r'^h_s .*$', 'h_cg = { value = 0.15, unit = "m", source = "x" }', "h_ra", "not below the sprung CoG"),
    (r'^h_u .*$', 'h_u = { value = 0.29, unit = "m", source = "x" }\nh_cg = { value = 0.25, unit = "m", source = "x" }',
     "h_ra", "exactly two of h_cg, h_s, h_ra"),
    (r'^h_ra .*$', '', "h_cg", "exactly two"),
])
def test_bad_field_names_file_key_reason(tmp_path, pattern, replacement, key, reason):
    path = _write_variant(tmp_path, "dallara_av21", pattern, replacement)
    if reason is None:
        V.load_vehicle(path)
        return
    with pytest.raises(V.VehicleFileError) as err:
        V.load_vehicle(path)
    msg = str(err.value)
    assert str(path) in msg and f"field '{key}" in msg and reason in msg, msg


def test_misspelling_suggests_the_field(tmp_path):
    path = _write_variant(tmp_path, "general_ev", r"^k_phi ", "K_phi ")
    with pytest.raises(V.VehicleFileError, match="did you mean 'k_phi'"):
        V.load_vehicle(path)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(V.VehicleFileError, match="file not found"):
        V.load_vehicle(tmp_path / "nope.toml")
    with pytest.raises(V.VehicleFileError, match="no shipped vehicle 'nope'"):
        V.load_vehicle("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\nmodel = [")
    with pytest.raises(V.VehicleFileError, match="not valid TOML"):
        V.load_vehicle(bad)


POSITIVE = [k for k in _NUMERIC_FIELDS if QUANTITIES[k].lo >= 0]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(key=st.sampled_from(POSITIVE),
       value=st.one_of(st.floats(max_value=0.0, allow_nan=False), st.just(math.inf), st.just(math.nan),
                       st.floats(min_value=1e9, allow_infinity=False)))
def test_any_implausible_or_non_finite_field_is_refused_in_code_too(ev, key, value):
    """Built in code (replace), not only from a file: 0, negatives, 1e9 and up (beyond every range),
    inf and NaN are refused naming the field."""
    if key in ("c_phi", "k_us_d", "h_ra") and value == 0.0:
        return                                # zero damping, neutral steer, a roll axis at ground: valid
    with pytest.raises(V.VehicleFileError) as err:
        ev.replace(**{key: value})
    assert f"'{key}'" in str(err.value)


def test_heights_are_what_they_say(tmp_path, dallara):
    """h_cg is the whole car's CoG: with h_s given, the roll axis is the sprung CoG (from the mass
    balance, not h_cg itself) less h_s; a roll axis at ground level is allowed."""
    m, m_s, m_u, h_u = dallara.m, dallara.m_s, dallara.m_u, dallara.h_u
    h_cg, h_s = 0.28, 0.1
    path = _write_variant(tmp_path, "dallara_av21", r"^h_ra .*$", f'h_cg = {{ value = {h_cg}, unit = "m", source = "x" }}')
    p = V.load_vehicle(path)
    h_sprung = (m * h_cg - m_u * h_u) / m_s            # hand-worked: m h_cg = m_s h_sprung + m_u h_u
    assert p.h_ra == pytest.approx(h_sprung - h_s, rel=1e-12) and p.h_cg == pytest.approx(h_cg, rel=1e-12)
    assert p.h_ra != pytest.approx(h_cg - h_s, rel=1e-3)     # the old reading of h_cg as the sprung CoG
    ground = _write_variant(tmp_path, "dallara_av21", r"^h_ra *= \{ value = [0-9.]+", "h_ra = { value = 0.0")
    assert V.load_vehicle(ground).h_R == 0.0
