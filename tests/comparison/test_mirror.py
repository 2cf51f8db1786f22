"""Mirror symmetry, a metamorphic oracle: a scenario mirrored left to right (its checkpoints' y, its
bank and its yaw-rate demand negated) must give the mirrored closed loop to rounding, on every plant
and controller.  A one-sided bug anywhere (a sign, a bound tested on one side, a left wheel where a
right one belongs) breaks it.

The parity of each column is physics, written here: lateral and yaw quantities change sign, left
and right wheels swap, speeds, loads, costs and margins stay."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from comparison.closed_loop import run_closed_loop
from vehicle.scenarios import load_scenario

DATA = Path(__file__).resolve().parents[2] / "data" / "scenarios"

#: columns that change sign in the mirror (a wheel suffix _fl/_fr/_rl/_rr is swapped as well)
ODD = {"y", "psi", "v_y", "r", "phi", "phi_dot", "e_y", "bank", "rear_slip", "RI", "r_d",
       "disturbance_lateral", "disturbance_yaw", "disturbance_roll"}
ODD_PREFIXES = ("steer_", "applied_steer_", "alpha_", "F_y_")
#: columns that stay (everything else numeric must be listed, so that a new column is judged)
EVEN = {"x", "u", "s", "trim_alpha", "cost", "iterations", "margin_rear_slip", "margin_yaw_rate", "margin_RI",
        "plan_defect"}
#: residuals of a solver's answer (the NMPC's plan against its inputs re-simulated, about 1e-5): they
#: mirror to the solver's tolerance, not to rounding
RESIDUALS = {"plan_defect": 1e-3}
EVEN_PREFIXES = ("torque_", "applied_torque_", "F_z_", "sigma_", "omega_")
#: the controller's bookkeeping, not the motion
SKIP = {"solve_time", "step_time"}
SWAP = {"fl": "fr", "fr": "fl", "rl": "rr", "rr": "rl"}


def mirrored(text: str) -> str:
    """A scenario file's text mirrored left to right."""
    text = re.sub(r'^name = "(.*)"', r'name = "\1_mirrored"', text, count=1, flags=re.M)

    def points(m):
        pts = [[float(a), -float(b)] for a, b in re.findall(r"\[\s*([-\d.e]+)\s*,\s*([-\d.e]+)\s*\]", m.group(1))]
        return "checkpoints = [" + ", ".join(f"[{a!r}, {b!r}]" for a, b in pts) + "]"
    text = re.sub(r"^checkpoints = (\[.*\])$", points, text, flags=re.M)
    for key in ("bank", "delta_d"):
        text = re.sub(rf"^{key} = (\S+)", lambda m: f"{key} = {-float(m.group(1))!r}", text, flags=re.M)
    return text


def _partner(col: str) -> tuple[str, int]:
    """The mirrored run's column that matches ``col``, and the sign between them."""
    stem, _, wheel = col.rpartition("_")
    other = f"{stem}_{SWAP[wheel]}" if wheel in SWAP else col
    if col in ODD or col.startswith(ODD_PREFIXES):
        return other, -1
    if col in EVEN or col.startswith(EVEN_PREFIXES):
        return other, 1
    raise AssertionError(f"column {col!r} has no parity in this test: add it to ODD or EVEN")


def assert_mirrored(a, b, rtol=1e-7):
    assert a.attrs["status"] == b.attrs["status"] and len(a) == len(b)
    for col in a.columns:
        if col in SKIP or a[col].dtype.kind not in "fiu":
            if col not in SKIP:
                assert (a[col].astype(str).to_numpy() == b[col].astype(str).to_numpy()).all(), col
            continue
        other, sign = _partner(col)
        x, y = a[col].to_numpy(float), sign * b[other].to_numpy(float)
        assert (np.isnan(x) == np.isnan(y)).all(), col
        scale = max(np.nanmax(np.abs(x)) if np.isfinite(x).any() else 0.0, 1e-9)
        np.testing.assert_allclose(x, y, rtol=0, atol=max(rtol, RESIDUALS.get(col, 0.0)) * scale, equal_nan=True,
                                   err_msg=col)


#: CommonRoad's BMW 320i tire set is asymmetric on purpose in four combined-slip coefficients (a
#: lateral force from drive slip of one sign, r_vy1 and r_vy3; a shifted curve, r_by3; a shifted
#: longitudinal curve, r_hx1): its plants are mirrored with those set to 0 (the adapter's symmetry),
#: and test_commonroads_tires_are_asymmetric measures what they do.
ASYMMETRIC_TIRE = ("r_by3", "r_vy1", "r_vy3", "r_hx1")


@pytest.fixture
def symmetric_commonroad_tires(monkeypatch):
    import vehicle.commonroad_plant as CP
    real = CP.commonroad_parameters

    def symmetric(vehicle):
        p = real(vehicle)
        for k in ASYMMETRIC_TIRE:
            setattr(p.tire, k, 0.0)
        return p
    monkeypatch.setattr(CP, "commonroad_parameters", symmetric)


def _steer_steps(kind, sign, steps=40):
    """A CommonRoad plant's (y, v_y, r, phi, x, u) after a front steer step of sign * 0.02 rad at 35 m/s."""
    import vehicle as V
    from vehicle.commonroad_plant import CommonRoadPlant
    from vehicle.plant_interface import Start
    plant, env = CommonRoadPlant(kind, speed=35.0, vehicle="bmw_320i"), V.Environment()
    x, w, out = plant.reset(Start(speed=35.0), env), np.zeros(8), []
    w[1] = w[3] = sign * 0.02
    for _ in range(steps):
        x = plant.step(x, w, 0.05, env)
        m = plant.measure(x)
        out.append([m[k] for k in ("y", "v_y", "r", "phi", "x", "u")])
    return np.array(out)


@pytest.mark.parametrize("kind", ["commonroad-std", "commonroad-mb"])
def test_commonroads_tires_are_asymmetric_and_the_adapter_is_not(kind, request):
    """The shipped tire set: a steer step left and the same step right differ by over 1 % in v_y.
    With the four coefficients at 0 the adapter's plant is mirrored to rounding."""
    parity = np.array([-1, -1, -1, -1, 1, 1])
    left, right = _steer_steps(kind, 1), _steer_steps(kind, -1)
    v_y = np.abs(left[:, 1] + right[:, 1]).max() / np.abs(left[:, 1]).max()
    assert v_y > 0.01
    request.getfixturevalue("symmetric_commonroad_tires")
    left, right = _steer_steps(kind, 1), _steer_steps(kind, -1)
    np.testing.assert_allclose(left, parity * right, rtol=0, atol=1e-12 * np.abs(left).max())


def _pair(tmp_path, name, **kw):
    f = tmp_path / f"{name}_mirrored.toml"
    f.write_text(mirrored((DATA / f"{name}.toml").read_text()))
    return run_closed_loop(load_scenario(name), **kw), run_closed_loop(load_scenario(f), **kw)


@pytest.mark.parametrize("name, controller, plant, steps", [
    ("dallara_overtake_nominal", "realtime", None, 140),
    ("dallara_overtake_bank23", "realtime", None, 140),            # the bank: trims, the roll on a banked road
    ("dallara_overtake_state_error5", "realtime", None, 80),
    ("ev_torque_vectoring", "realtime", None, 250),                # torque vectoring: left and right wheels
    ("ev_torque_vectoring_limit", "realtime", None, 120),          # the slip and roll limits binding
    ("bmw_double_lane_change", "realtime", "latstab", 120),        # servo, rate limit, dead time, estimator
    ("bmw_double_lane_change", "realtime", "commonroad-std", 60),  # CommonRoad through the adapter
    ("bmw_double_lane_change", "realtime", "commonroad-st", 60),
    ("dallara_overtake_nominal", "comparison.user_example:LQRController", "comparison.user_example:BicyclePlant", 60),
    ("dallara_overtake_bank23", "cftoc", None, 25),
    ("ev_torque_vectoring_limit", "cftoc", None, 20),
])
def test_a_mirrored_scenario_gives_the_mirrored_closed_loop(tmp_path, request, name, controller, plant, steps):
    if str(plant).startswith("commonroad"):
        request.getfixturevalue("symmetric_commonroad_tires")
    a, b = _pair(tmp_path, name, controller=controller, plant=plant, steps=steps)
    assert a.attrs["status"] == "completed"
    assert np.abs(a.y).max() > 0.1 or np.abs(a.r).max() > 0.01        # it went somewhere to mirror
    # at the limit (slip, roll and wheel-speed bounds switching) the solver's sums, taken over the
    # wheels in another order, differ in the last bits, and the closed loop carries that on
    assert_mirrored(a, b, rtol=1e-5 if name.endswith("_limit") else 1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("name, controller, plant, steps", [
    ("bmw_double_lane_change", "realtime", "commonroad-mb", 60),
    ("dallara_overtake_bank23", "nmpc", None, 10),
])
def test_a_mirrored_scenario_on_the_slow_plants_and_controllers(tmp_path, request, name, controller, plant, steps):
    if str(plant).startswith("commonroad"):
        request.getfixturevalue("symmetric_commonroad_tires")
    a, b = _pair(tmp_path, name, controller=controller, plant=plant, steps=steps)
    assert_mirrored(a, b, rtol=1e-6)


@pytest.mark.parametrize("bug", ["report", "dynamics"])
def test_the_mirror_test_sees_a_one_sided_bug(tmp_path, monkeypatch, bug):
    """Planted one-sided bugs: the left rear tire's slip reported 1 % high when positive; a plant
    that yaws 0.01 % faster to the left than to the right."""
    from vehicle import plant as plant_module
    if bug == "report":
        real = plant_module.Plant.diagnostics

        def one_sided(self, x, w):
            d = real(self, x, w)
            return {**d, "alpha_rl": d["alpha_rl"] * 1.01} if d["alpha_rl"] > 0 else d
        monkeypatch.setattr(plant_module.Plant, "diagnostics", one_sided)
    else:
        real = plant_module.Plant.step

        def one_sided(self, x, w, dt, env=None):
            x1 = real(self, x, w, dt, env).copy()
            i = self.states.index("r")
            x1[i] *= 1.0001 if x1[i] > 0 else 1.0
            return x1
        monkeypatch.setattr(plant_module.Plant, "step", one_sided)
    a, b = _pair(tmp_path, "dallara_overtake_nominal", controller="realtime", steps=60)
    with pytest.raises(AssertionError):
        assert_mirrored(a, b)


def test_every_numeric_column_has_a_parity(tmp_path):
    """A column added to the trajectory must be judged here: even or odd."""
    a = run_closed_loop(load_scenario("bmw_double_lane_change"), "realtime", steps=3)
    for col in a.columns:
        if col not in SKIP and a[col].dtype.kind in "fiu":
            _partner(col)
