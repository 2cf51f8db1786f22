"""Offset-free tracking in closed loop (vehicle.disturbance, vehicle.targets), judged by the time series
over the last seconds, not the end point: no steady offset under a side force the model does not know
and under a tire-stiffness error either way, with an ideal servo and behind the shipped road-car
actuators; no oscillation; the estimate equal to the force; the realtime QP and the CFTOC on the same
problems.  The side force enters a plant written here (latstab's plant on Python floats with the force
added to its equations), not the controller's model."""
import dataclasses

import numpy as np
import pytest

import vehicle as V
from vehicle.actuators import Actuators
from vehicle.scenarios import load_scenario

from comparison.closed_loop import run_closed_loop

CURVE = load_scenario("bmw_curve_06g")
LANE = load_scenario("bmw_double_lane_change_06g")
FORCE = 800.0          # N


def _ideal(sc):
    """The scenario with an ideal servo (no lag, rate limit or dead time), and a controller that knows it."""
    s = dataclasses.replace(sc.settings, steer_time_constant=0.0, dead_time=0.0, steer_rate_max=None)
    return dataclasses.replace(sc, actuators=Actuators(), settings=s)


def _stiffness(p, factor):
    """The plant's vehicle whose tires are 1/factor as stiff as the controller's: the controller's is factor x."""
    return p.replace(C_alpha=p.C_alpha / factor, C_alpha_f=p.C_alpha_f / factor, C_alpha_r=p.C_alpha_r / factor)


class SideForcePlant(V.Plant):
    """latstab's plant with a constant lateral force: as a field on the whole car (every mass pushed
    alike, like a bank's gravity: v_y_dot + F/m), or at the roll axis among the tire forces (it then
    also rolls the body through the sprung mass's inertia)."""

    def __init__(self, p, force, where="field"):
        super().__init__(p, V.make_tire(p), V.Environment(), engine="python")
        self.force, self.where = float(force), where
        self.name = f"latstab + {force:g} N side force ({where})"

    def rhs_vector(self, x, w):
        d = super().rhs_vector(x, w)
        p = self.params
        iv, iphid = self.states.index("v_y"), self.states.index("phi_dot")
        if self.where == "field":
            d[iv] += self.force / p.m
        else:        # m a' - m_s h_s phi_ddot = F_Y + F, I phi_ddot - m_s h_s a' = ...
            D = p.roll_denominator
            d[iv] += p.I_xx_roll * self.force / D
            d[iphid] += p.m_s * p.h_s * self.force / D
        return d


def _steady(df, seconds=5.0):
    return df[df.index >= df.index[-1] - seconds]


@pytest.fixture(scope="module")
def ideal_force():
    sc = _ideal(CURVE)
    return run_closed_loop(sc, "realtime", plant=SideForcePlant(sc.vehicle, FORCE))


def test_a_side_force_leaves_no_offset_and_is_estimated(ideal_force):
    df = ideal_force
    last = _steady(df)
    assert df.attrs["status"] == "completed"
    assert abs(last.e_y.mean()) <= 1e-3 and last.e_y.std() < 1e-4
    assert last.disturbance_lateral.mean() == pytest.approx(FORCE / CURVE.vehicle.m, rel=0.02)
    assert last.disturbance_lateral.std() < 1e-4 * FORCE / CURVE.vehicle.m


def test_a_side_force_at_the_roll_axis_leaves_no_offset_either():
    """The same force among the tire forces rolls the body too: the roll disturbance takes that part."""
    sc = _ideal(CURVE)
    df = run_closed_loop(sc, "realtime", plant=SideForcePlant(sc.vehicle, FORCE, where="roll axis"))
    last = _steady(df)
    assert abs(last.e_y.mean()) <= 1e-3 and last.steer_fl.std() < 1e-6


@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_a_stiffness_error_with_an_ideal_servo_leaves_no_offset(factor):
    sc = _ideal(CURVE)
    df = run_closed_loop(sc, "realtime", plant_params=_stiffness(sc.vehicle, factor))
    last = _steady(df)
    assert abs(last.e_y.mean()) <= 1e-3
    assert last.steer_fl.std() < 1e-6


@pytest.mark.parametrize("factor", [0.7, 1.0, 1.3])
def test_behind_the_road_car_actuators_no_limit_cycle_and_no_offset(factor):
    """The shipped 50 ms servo lag, 20 ms dead time and 0.4 rad/s rate limit: steady over the last 5 s
    (the oscillation of the design without actuator states had a steer std of 0.0135 rad here)."""
    df = run_closed_loop(CURVE, "realtime", plant_params=_stiffness(CURVE.vehicle, factor))
    last = _steady(df)
    assert df.attrs["status"] == "completed" and (df.status == "optimal").all()
    assert last.steer_fl.std() <= 1e-3 and last.applied_steer_fl.std() <= 1e-3
    assert abs(last.e_y.mean()) <= 2e-3


def test_the_lane_change_does_not_oscillate_after_the_manoeuvre():
    """bmw_double_lane_change_06g behind the same actuators: steady over its last 2 s, and no worse than
    the rate-aware MPC without the estimator."""
    df = run_closed_loop(LANE, "realtime")
    plain = run_closed_loop(dataclasses.replace(LANE, settings=dataclasses.replace(LANE.settings, offset_free=False)),
                            "realtime")
    assert _steady(df, 2.0).steer_fl.std() <= 1e-3
    rms = lambda d: float(np.sqrt(np.mean(d.e_y ** 2)))     # noqa: E731
    assert rms(df) <= rms(plain) * 1.001
    # total variation of the applied steer: no chatter (the design without actuator states: 1.67 rad)
    assert np.abs(np.diff(df.applied_steer_fl)).sum() < 0.5


def test_a_plant_object_gets_the_scenarios_actuators():
    """A plant given as an object runs behind [actuators] (applied_* columns, lagging the command);
    one that brings its own servo is refused rather than given a second."""
    plant = V.Plant(CURVE.vehicle, V.make_tire(CURVE.vehicle), V.Environment())
    df = run_closed_loop(CURVE, "realtime", plant=plant, steps=40)
    assert "applied_steer_fl" in df and df.attrs["plant"].endswith("+ actuators")
    assert not np.allclose(df.applied_steer_fl, df.steer_fl)
    pytest.importorskip("vehiclemodels")
    from vehicle.commonroad_plant import CommonRoadPlant
    with pytest.raises(ValueError, match="brings its own actuators"):
        run_closed_loop(CURVE, "realtime", plant=CommonRoadPlant("commonroad-mb", speed=35.0), steps=2)


@pytest.mark.ipopt
@pytest.mark.parametrize("name", ["bmw_curve_06g", "bmw_double_lane_change_06g"])
def test_realtime_qp_and_cftoc_solve_the_same_offset_free_problems(name):
    """Every 10th step's problem (servo, rate and increment states, the disturbance, the target) solved
    by the realtime QP and by the Pyomo CFTOC: the first moves agree to 1e-6 of the input range."""
    from comparison.crosscheck import crosscheck, summarize
    sc = load_scenario(name)
    per, _ = crosscheck(sc, steps=120, every=10, linearization="jacobian")
    row = summarize(per).iloc[0]
    assert row.both_optimal == row.problems == 12 and row.max_du_scaled < 1e-6
    assert per.realtime_flags.eq("").all()


@pytest.mark.ipopt
def test_nmpc_carries_the_servo_and_refuses_the_filter():
    from comparison.controllers import make_controller
    sc = dataclasses.replace(LANE, settings=dataclasses.replace(LANE.settings, offset_free=False))
    df = run_closed_loop(sc, "nmpc", steps=12)
    assert df.attrs["status"] == "completed" and (df.status == "optimal").all()
    with pytest.raises(ValueError, match="offset_free is not available for the NMPC"):
        make_controller("nmpc", LANE)
