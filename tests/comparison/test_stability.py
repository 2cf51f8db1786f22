"""The closed-loop stability check (comparison.stability) against the closed loop's own time series:
a certified loop's perturbation decays at the rate its spectral radius says, a flagged one oscillates
at about the frequency it names, and the delay margin separates a stable from an unstable plant dead
time.  The design that oscillated at 2.8 Hz on bmw_curve_06g is a fixture (legacy_offset_free)."""
import dataclasses

import numpy as np
import pytest

from vehicle.scenarios import load_scenario, shipped_scenarios

from comparison.closed_loop import run_closed_loop
from comparison.stability import SteadyLine, closed_loop_stability, condition_stability, steady_conditions

from .legacy_offset_free import LegacyOffsetFree

CURVE = load_scenario("bmw_curve_06g")
#: a mis-tuned estimator: disturbances 200 times as quick as the shipped ones and no servo in the model
MISTUNED = dataclasses.replace(CURVE.settings, steer_time_constant=0.0, disturbance_noise=(2.0, 0.4, 2.0, 1.0))


def _steer_spectrum(df, seconds=5.0):
    last = df[df.index >= df.index[-1] - seconds]
    s = last.steer_fl.to_numpy() - last.steer_fl.mean()
    f = np.fft.rfftfreq(len(s), df.index[1] - df.index[0])
    return float(np.std(s)), float(f[np.argmax(np.abs(np.fft.rfft(s)))])


def test_a_steady_line_projects_its_own_poses():
    for kappa in (0.0, 1 / 208.0, -1 / 150.0):
        line = SteadyLine(kappa, 0.0)
        for s in (0.0, 30.0, 200.0):
            x, y, h = line.pose(s)
            n = np.array([-np.sin(h), np.cos(h)])           # the normal to the left
            got = line.project(x + 0.7 * n[0], y + 0.7 * n[1], h + 0.01)
            assert got == pytest.approx((s, 0.7, 0.01), abs=1e-9)


def test_the_conditions_of_an_oval_are_its_turn_and_straights():
    oval = load_scenario("oval_45")
    labels = [c[0] for c in steady_conditions(oval)]
    assert labels == ["turn", "front straight", "back straight"]
    assert steady_conditions(load_scenario("dallara_overtake_bank23"))[0][2] == pytest.approx(0.4)


@pytest.fixture(scope="module")
def shipped_curve():
    return closed_loop_stability(CURVE)


def test_the_shipped_road_car_curve_is_certified_with_a_delay_margin(shipped_curve):
    r = shipped_curve
    assert r.stable and r.spectral_radius < 0.97
    assert [c.label for c in r.conditions] == ["turn", "front straight"]
    for c in r.conditions:
        assert c.residual < 1e-8 and 0.03 < c.delay_margin < 0.5


def _on_the_turn(sc, steps):
    """The scenario on a line of its turn's curvature that never ends (no transition to a straight)."""
    return dataclasses.replace(sc, reference={"kind": "oval", "track": SteadyLine(1 / 208.0, 0.0)}, steps=steps)


def _softer(p, factor=0.7):
    return p.replace(C_alpha=p.C_alpha / factor, C_alpha_f=p.C_alpha_f / factor, C_alpha_r=p.C_alpha_r / factor)


def test_a_certified_loop_decays_at_its_spectral_radius():
    """On the turn, the plant's tires 30 % softer than the controller's: the closed loop's own time series
    (the disturbance estimate taking up the mismatch, the steer, the offset) approaches its steady state
    as rho^k, rho the spectral radius of the loop linearized with that plant, to 3e-4 per sample."""
    pp = _softer(CURVE.vehicle)
    c = condition_stability(CURVE, "turn", 1 / 208.0, 0.0, plant_params=pp, delay_margin=False)
    df = run_closed_loop(_on_the_turn(CURVE, 300), "realtime", plant_params=pp)
    for col in ("disturbance_lateral", "steer_fl", "e_y"):
        e = np.abs(df[col].to_numpy() - df[col].iloc[-1])
        rate = np.exp(np.log(e[200] / e[100]) / 100)
        assert rate == pytest.approx(c.spectral_radius, abs=3e-4), col


def test_a_mistuned_estimator_is_flagged_and_oscillates():
    sc = dataclasses.replace(CURVE, settings=MISTUNED)
    r = closed_loop_stability(sc, delay_margin=False)
    assert not r.stable and r.spectral_radius >= 1.05
    f_pred = r.conditions[0].dominant.frequency(sc.dt)
    assert 2.0 < f_pred < 3.5
    df = run_closed_loop(sc, "realtime")
    std, f = _steer_spectrum(df)
    assert std > 5e-3                                          # a limit cycle on the rate limit


def test_the_design_without_actuator_states_is_predicted_to_oscillate():
    """The fixture reproduces the shipped design before the actuator states: it oscillates at 2.8 Hz
    on bmw_curve_06g (steer std 0.0186 rad), and the check finds its unstable mode near 3 Hz (the limit
    cycle on the rate limit runs a little slower than the linear mode)."""
    df = run_closed_loop(CURVE, LegacyOffsetFree(CURVE))
    std, f = _steer_spectrum(df)
    assert std == pytest.approx(0.0186, rel=0.05) and f == pytest.approx(2.8, abs=0.1)
    r = closed_loop_stability(CURVE, controller=LegacyOffsetFree(CURVE), delay_margin=False)
    turn = r.conditions[0]
    assert not turn.stable and turn.spectral_radius > 1.05
    assert turn.dominant.frequency(CURVE.dt) == pytest.approx(2.8, rel=0.2)
    assert turn.dominant.damping < 0


@pytest.mark.slow
def test_the_delay_margin_separates_stable_from_unstable(shipped_curve):
    """A plant dead time 15 % below the margin (the controller not told) leaves the curve steady; 30 %
    above it, the loop oscillates."""
    margin = shipped_curve.conditions[0].delay_margin
    out = {}
    for factor in (0.85, 1.3):
        act = dataclasses.replace(CURVE.actuators, steer_dead_time=CURVE.actuators.steer_dead_time + factor * margin)
        df = run_closed_loop(dataclasses.replace(_on_the_turn(CURVE, 500), actuators=act), "realtime")
        out[factor] = _steer_spectrum(df)[0]
    assert out[0.85] < 1e-5 and out[1.3] > 1e-3


CI_SCENARIOS = ["bmw_double_lane_change_06g", "bmw_overtake", "dallara_overtake_bank23", "oval_45"]


@pytest.mark.parametrize("name", CI_SCENARIOS)
def test_shipped_scenarios_are_certified(name):
    sc = load_scenario(name)
    r = closed_loop_stability(sc, plant="latstab", delay_margin=False)
    assert r.stable, r.table()


#: shipped scenarios without a steady state to certify, and why (the check says so itself: tested)
NO_STEADY_STATE = {
    "ev_torque_vectoring_limit": "at the rear-slip bound r swings at 0.2 Hz while the torques' split drifts for 40 s",
    "oval_60": "the paper's tires cannot hold the turn at 60 m/s: the car leaves the line",
}


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in shipped_scenarios() if n not in CI_SCENARIOS + ["bmw_curve_06g"]])
def test_every_shipped_scenario_is_certified(name):
    sc = load_scenario(name)
    if name in NO_STEADY_STATE:
        with pytest.raises(ValueError, match="no steady state|leaves the trim"):
            closed_loop_stability(sc, plant="latstab", delay_margin=False)
        return
    r = closed_loop_stability(sc, plant="latstab", delay_margin=False)
    assert r.stable, r.table()


def test_command_line_names_an_unstable_loop(tmp_path, capsys):
    from comparison.cli import main
    text = open(CURVE.path).read().replace("offset_free = true", "offset_free = true\nsteer_time_constant = 0.0\n"
                                           "disturbance_noise = [2.0, 0.4, 2.0, 1.0]")
    f = tmp_path / "mistuned.toml"
    f.write_text(text)
    assert main(["stability", str(f), "--no-delay-margin"]) == 1
    out = capsys.readouterr().out
    assert "UNSTABLE" in out.splitlines()[-1] and "Hz" in out
    assert main(["run", str(f), "--steps", "5", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("WARNING: the closed loop linearized on latstab's plant is UNSTABLE")
    assert "spectral_radius" in out


def test_a_controller_that_does_not_expose_its_loop_is_refused():
    class Opaque:
        name = "opaque"

        def step(self, *a, **k):
            raise AssertionError("not reached")
    with pytest.raises(ValueError, match="loop_state and set_loop_state"):
        condition_stability(CURVE, "turn", 1 / 208.0, 0.0, controller=Opaque())
