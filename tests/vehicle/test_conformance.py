"""The plant conformance check (vehicle.conformance): every shipped plant passes it, and a wrapper
of latstab's own plant with one convention wrong fails exactly the check that names that fault."""
import math

import numpy as np
import pytest

import vehicle as V
from vehicle.conformance import default_speed, plant_conformance
from vehicle.geometry import WHEELS

BMW = V.load_vehicle("commonroad_bmw_320i")
EV = V.load_vehicle("general_ev")


class Wrapper:
    """latstab's plant behind a wrapper that changes what it reports (the faults below)."""

    def __init__(self, p):
        self.inner = V.Plant(p, V.make_tire(p), V.Environment())
        self.p = p
        self.name = f"{type(self).__name__} of latstab"

    def reset(self, start, env=None):
        return self.inner.reset(start, env)

    def step(self, x, command, dt, env=None):
        return self.inner.step(x, command, dt, env)

    def measure(self, x):
        return self.inner.measure(x)

    def report(self, x, command, env=None):
        return self.inner.report(x, command, env)


class DelayedVy(Wrapper):
    """v_y read 50 ms late (a delay line of v_y at the last six 10 ms samples in the state, the oldest read)."""

    def reset(self, start, env=None):
        x = np.asarray(self.inner.reset(start, env), float)
        return np.concatenate([x, np.full(6, x[4])])

    def step(self, x, command, dt, env=None):
        n = len(self.inner.states)
        nxt = self.inner.step(x[:n], command, dt, env)
        return np.concatenate([nxt, x[n + 1:], [nxt[4]]])

    def measure(self, x):
        n = len(self.inner.states)
        out = self.inner.measure(x[:n])
        out["v_y"] = float(x[n])          # the oldest: 50 ms ago
        return out

    def report(self, x, command, env=None):
        return self.inner.report(x[:len(self.inner.states)], command, env)


class RollingBodyVy(Wrapper):
    """v_y of the sprung mass's CoG, which rolls: h_s above the roll axis, it moves by -h_s phi_dot."""

    def measure(self, x):
        out = self.inner.measure(x)
        out["v_y"] -= self.p.h_s * out["phi_dot"]
        return out


class RollFlipped(Wrapper):
    def measure(self, x):
        out = self.inner.measure(x)
        out["phi"], out["phi_dot"] = -out["phi"], -out["phi_dot"]
        return out


def _swap(d: dict, keys) -> dict:
    out = dict(d)
    for q in keys:
        for a, b in (("fl", "fr"), ("rl", "rr")):
            if f"{q}_{a}" in d:
                out[f"{q}_{a}"], out[f"{q}_{b}"] = d[f"{q}_{b}"], d[f"{q}_{a}"]
    return out


class WheelsSwapped(Wrapper):
    """Left and right wheels swapped in what is reported (as a mis-read wheel order would)."""

    def measure(self, x):
        return _swap(self.inner.measure(x), ("omega",))

    def report(self, x, command, env=None):
        return _swap(self.inner.report(x, command, env), ("alpha", "F_z", "F_y", "sigma"))


class SlipFlipped(Wrapper):
    def report(self, x, command, env=None):
        out = dict(self.inner.report(x, command, env))
        for w in WHEELS:
            out[f"alpha_{w}"] = -out[f"alpha_{w}"]
        return out


class HeadingDegrees(Wrapper):
    def measure(self, x):
        out = self.inner.measure(x)
        out["psi"] = math.degrees(out["psi"])
        return out


class RIFlipped(Wrapper):
    def report(self, x, command, env=None):
        out = dict(self.inner.report(x, command, env))
        out["RI"] = -out["RI"]
        return out


class YawRateDegrees(Wrapper):
    def measure(self, x):
        out = self.inner.measure(x)
        out["r"] = math.degrees(out["r"])
        return out


FAULTS = {
    "v_y delayed by 50 ms": (DelayedVy, "position kinematics"),
    "v_y of the rolling body at its CoG height": (RollingBodyVy, "position kinematics"),
    "roll sign flipped": (RollFlipped, "roll sign"),
    "left and right wheels swapped": (WheelsSwapped, "wheel order"),
    "slip-angle sign flipped": (SlipFlipped, "slip angles"),
    "heading in degrees": (HeadingDegrees, "heading"),
    "RI sign flipped": (RIFlipped, "RI"),
    "yaw rate in deg/s": (YawRateDegrees, "yaw rate"),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_a_wrapper_with_one_fault_fails_exactly_the_check_that_names_it(fault):
    cls, check = FAULTS[fault]
    report = plant_conformance(cls(BMW), BMW)
    assert report.failed() == [check], report.table()


def test_wheels_swapped_on_the_ev_fails_the_wheel_order_by_loads_speeds_and_torque_steps():
    """The EV has wheel speeds and takes wheel torques: the swap shows in all three of the check's parts."""
    report = plant_conformance(WheelsSwapped(EV), EV)
    assert report.failed() == ["wheel order"], report.table()
    detail = report.check("wheel order").detail
    assert "load" in detail and "faster" in detail


class SpeedHigh(Wrapper):
    """u reported 1 % high (a wheel radius off in a speed estimate)."""

    def measure(self, x):
        out = self.inner.measure(x)
        out["u"] *= 1.01
        return out


def test_a_wrong_speed_fails_position_kinematics_along_the_car_not_across():
    """The residual is split into the car's frame: a speed 1 % high (0.2 m/s at 20 m/s) is all
    longitudinal, through turns of up to 1.6 rad of heading."""
    report = plant_conformance(SpeedHigh(BMW), BMW)
    assert report.failed() == ["position kinematics"], report.table()
    detail = report.check("position kinematics").detail
    lateral = float(detail.split("lateral ")[1].split(" m/s")[0])
    longitudinal = float(detail.split("longitudinal ")[1].split(" m/s")[0])
    assert longitudinal == pytest.approx(0.2, rel=0.05) and lateral < 1e-3


def test_the_delayed_v_y_is_named_as_a_delay():
    report = plant_conformance(DelayedVy(BMW), BMW)
    assert "delayed by 50 ms" in report.check("position kinematics").detail


@pytest.mark.parametrize("vehicle", ["commonroad_bmw_320i", "dallara_av21", "general_ev"])
def test_latstab_plant_passes_for_the_shipped_vehicles(vehicle):
    p = V.load_vehicle(vehicle)
    report = plant_conformance(V.Plant(p, V.make_tire(p), V.Environment()), p)
    report.assert_ok()
    # every check the plant has outputs for was judged
    assert [c.name for c in report.checks if c.status != "pass"] == (["wheel speeds"] if p.model == "vhs" else [])


def test_oversteering_car_is_checked_below_its_critical_speed():
    p = V.load_vehicle("dallara_av21")
    from vehicle.conformance import critical_speed
    assert critical_speed(p) == pytest.approx(22.7, abs=0.5)
    assert default_speed(p) == pytest.approx(0.7 * critical_speed(p))
    assert default_speed(BMW) == 20.0


@pytest.mark.parametrize("vehicle", ["commonroad_bmw_320i", "dallara_av21"])
def test_the_worked_example_plant_passes(vehicle):
    from comparison.plant_check_cmd import check_scenario
    from comparison.user_example import BicyclePlant
    p = V.load_vehicle(vehicle)
    report = plant_conformance(BicyclePlant(check_scenario(p, default_speed(p)), p), p)
    report.assert_ok()


def test_worked_example_honours_per_axle_stiffness():
    """Its axles take the file's C_alpha_f and C_alpha_r: the steady yaw gain is the single-track
    model's with them, and not with their mean (a 17 % stiffer rear changes it by more than the band)."""
    from comparison.plant_check_cmd import check_scenario
    from comparison.user_example import BicyclePlant
    plant = BicyclePlant(check_scenario(BMW, 20.0), BMW)
    assert (plant.C_f, plant.C_r) == (2 * BMW.C_alpha_f, 2 * BMW.C_alpha_r)
    report = plant_conformance(plant, BMW)
    assert report.check("steady yaw gain").value == pytest.approx(1.0, abs=0.01)
    mean = BMW.replace(C_alpha_f=None, C_alpha_r=None)
    assert plant_conformance(plant, mean).check("steady yaw gain").value != pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("kind", ["commonroad-mb", "commonroad-std", "commonroad-st"])
def test_commonroad_plants_pass(kind):
    pytest.importorskip("vehiclemodels")
    from vehicle.commonroad_plant import CommonRoadPlant
    report = plant_conformance(CommonRoadPlant(kind, speed=20.0), BMW, 20.0)
    report.assert_ok()
    assert report.check("slip angles").detail.startswith("every sample")      # it reports the servo's angle


def test_mb_with_the_unsprung_masses_blend_as_v_y_fails_position_kinematics():
    """The blend (b x16 + a x21)/(a + b) of the unsprung masses' lateral velocities lags MB's own
    v_y (x11, which its position and slip angles use)."""
    pytest.importorskip("vehiclemodels")
    from vehicle.commonroad_plant import CommonRoadPlant

    class Blend(CommonRoadPlant):
        def measure(self, x):
            out = super().measure(x)
            a, b = self.p.a, self.p.b
            out["v_y"] = float((b * x[15] + a * x[20]) / (a + b))
            return out
    report = plant_conformance(Blend("commonroad-mb", speed=20.0), BMW, 20.0)
    assert report.failed() == ["position kinematics"], report.table()


def test_report_table_names_every_check_and_the_failures():
    report = plant_conformance(HeadingDegrees(BMW), BMW)
    text = report.table()
    for c in report.checks:
        assert c.name in text
    assert text.splitlines()[-1] == "FAILED: heading"
    assert report.check("yaw rate").status == "not judged"
    with pytest.raises(AssertionError, match="FAILED: heading"):
        report.assert_ok()


def heading_in_degrees(scenario, vehicle):
    """A user's plant factory (module:attr) with one fault, for the command line."""
    return HeadingDegrees(vehicle)


def test_command_line_exits_1_naming_the_failed_check(capsys):
    from comparison.cli import main
    assert main(["plant-check", "tests.vehicle.test_conformance:heading_in_degrees",
                 "--vehicle", "commonroad_bmw_320i"]) == 1
    out = capsys.readouterr().out
    assert out.rstrip().splitlines()[-1] == "FAILED: heading"
    assert main(["plant-check", "latstab", "--vehicle", "commonroad_bmw_320i", "--speed", "25"]) == 0
    out = capsys.readouterr().out
    assert "at 25 m/s" in out and out.rstrip().endswith("all checks pass")
    assert main(["plant-check", "commonroad-mb", "--vehicle", "general_ev"]) == 2     # it cannot apply torques
