"""The CommonRoad multi-body adapter at its edges: the start settled for the documented 3 s, and the
report's wheel slips at a crawl (a wheel slower than 1 m/s), against the library's own tire calls."""
import numpy as np
import pytest

pytest.importorskip("vehiclemodels")

from vehicle.commonroad_plant import CommonRoadPlant  # noqa: E402
from vehicle.plant_interface import Start  # noqa: E402


def test_the_mb_start_is_settled_for_three_seconds_by_default(monkeypatch):
    """The class documents settle_time = 3 s for MB: reset integrates the start exactly that long,
    at the start's steer, and puts the car back at the origin with the start's heading."""
    plant = CommonRoadPlant("commonroad-mb", speed=30.0)
    assert plant.settle_time == 3.0
    calls, real = [], plant.step

    def record(x, command, dt, env=None):
        calls.append((dt, command.copy()))
        return real(x, command, dt, env)
    monkeypatch.setattr(plant, "step", record)
    x = plant.reset(Start(speed=30.0, v_y=0.0, r=0.0, steer=0.01, psi=0.3))
    assert len(calls) == 1 and calls[0][0] == 3.0 and np.count_nonzero(calls[0][1] == 0.01) == 2
    assert (x[0], x[1], x[4]) == (0.0, 0.0, 0.3)
    assert CommonRoadPlant("commonroad-std", speed=30.0).reset(Start(speed=30.0, v_y=0.0, r=0.0, steer=0.0)) is not None
    assert calls[1:] == []                      # only the multi-body start is settled


def test_mb_wheel_slips_at_a_crawl_are_the_librarys(monkeypatch):
    """At 0.6 m/s every wheel is slower than 1 m/s: its slip is still 1 - R_w omega / v_wheel."""
    import vehiclemodels.utils.tire_model as tm
    from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
    plant = CommonRoadPlant("commonroad-mb", speed=30.0)
    x = np.array(plant.reset(Start(speed=30.0, v_y=0.0, r=0.0, steer=0.0)), float)
    x[3] = 0.6
    x[23:27] = 0.6 / plant.p.R_w * np.array([1.02, 0.99, 1.01, 0.97])
    calls, real = [], tm.formula_lateral_comb

    def record(kappa, alpha, gamma, mu_y, F_z, F0_y, p):
        calls.append(kappa)
        return real(kappa, alpha, gamma, mu_y, F_z, F0_y, p)
    monkeypatch.setattr(tm, "formula_lateral_comb", record)
    vehicle_dynamics_mb(list(x), [0.0, 0.0], plant.p)
    monkeypatch.setattr(tm, "formula_lateral_comb", real)
    rep = plant.report(x)
    for kappa, wheel in zip(calls, ("fr", "fl", "rr", "rl")):
        assert rep[f"sigma_{wheel}"] == pytest.approx(-kappa, rel=1e-12, abs=1e-15), wheel
    assert rep["sigma_rl"] == pytest.approx(-(1 - 0.97), rel=0.01)     # about the wheel's own 3 % slip
