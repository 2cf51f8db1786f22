"""CommonRoad plants: the state mapping to ISO conventions, the settled start, the vehicle bridge."""
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("vehiclemodels")

import vehicle as V  # noqa: E402
from vehicle.commonroad_plant import CommonRoadPlant, commonroad_parameters  # noqa: E402
from vehicle.commonroad_vehicle import commonroad_entries, commonroad_vehicle_toml  # noqa: E402
from vehicle.plant_interface import Start, check_plant  # noqa: E402

DATA = Path(str(resources.files("latstab_data"))) / "vehicles"
STEER = 0.01      # rad: a steady left turn of about 0.37 g at 30 m/s


@pytest.fixture(scope="module")
def steady_turns():
    """Each model after 6 s of a held left steer at 30 m/s."""
    out = {}
    for kind in ("commonroad-mb", "commonroad-std", "commonroad-st"):
        plant = CommonRoadPlant(kind, speed=30.0)
        check_plant(plant)
        x = plant.reset(Start(speed=30.0))
        cmd = np.zeros(8)
        cmd[1] = cmd[3] = STEER
        for _ in range(120):
            x = plant.step(x, cmd, 0.05)
        out[kind] = (plant, x, cmd)
    return out


def test_mb_left_turn_reads_as_iso(steady_turns):
    plant, x, cmd = steady_turns["commonroad-mb"]
    m, rep = plant.measure(x), plant.report(x, cmd)
    assert m["r"] > 0.1 and m["u"] == pytest.approx(30.0, abs=0.05)
    # ISO: a left turn rolls the body right side down (positive); the outer (right) wheels carry more
    # load and spin faster; every tire pushes left (positive slip angle and force)
    assert m["phi"] > 0.02
    assert rep["F_z_fr"] > rep["F_z_fl"] + 1000 and rep["F_z_rr"] > rep["F_z_rl"] + 1000
    assert m["omega_fr"] > m["omega_fl"] and m["omega_rr"] > m["omega_rl"]
    assert all(rep[f"alpha_{w}"] > 0 and rep[f"F_y_{w}"] > 0 for w in ("fl", "fr", "rl", "rr"))
    assert rep["RI"] > 0
    # the lateral forces hold the turn: sum F_y cos(steer) on the axles ~ m u r (steady, small slip)
    p = plant.p
    F = sum(rep[f"F_y_{w}"] * (math.cos(STEER) if w[0] == "f" else 1.0) for w in ("fl", "fr", "rl", "rr"))
    assert F == pytest.approx(p.m * m["u"] * m["r"], rel=0.03)
    # in steady cornering the axles' point and the sprung mass move alike (MB's own v_y, x11)
    assert m["v_y"] == pytest.approx(x[10], rel=1e-3, abs=1e-4)


def test_bridge_roll_stiffness_predicts_mb_roll(steady_turns):
    """The bridge's k_phi (suspension and tire springs in series) against MB's own steady roll."""
    plant, x, _ = steady_turns["commonroad-mb"]
    m = plant.measure(x)
    e = commonroad_entries("bmw_320i")
    m_s, h_s, k_phi = e["m_s"][0], e["h_s"][0], e["k_phi"][0]
    a_y = m["u"] * m["r"]
    phi = m_s * a_y * h_s / (k_phi - m_s * V.GRAVITY * h_s)
    assert m["phi"] == pytest.approx(phi, rel=0.05)


@pytest.mark.parametrize("kind", ["commonroad-std", "commonroad-st"])
def test_single_track_has_no_roll_and_reports_ri_missing(steady_turns, kind):
    plant, x, cmd = steady_turns[kind]
    m, rep = plant.measure(x), plant.report(x, cmd)
    assert m["phi"] == 0.0 and m["phi_dot"] == 0.0 and m["r"] > 0.1
    assert math.isnan(rep["RI"])
    assert rep["alpha_fl"] == rep["alpha_fr"] > 0 and rep["F_y_rl"] == rep["F_y_rr"] > 0
    # the three models agree on the steady yaw rate within 10 %
    r_mb = steady_turns["commonroad-mb"][0].measure(steady_turns["commonroad-mb"][1])["r"]
    assert m["r"] == pytest.approx(r_mb, rel=0.1)


def test_mb_start_is_settled():
    """init_mb springs the suspension from a static guess (vertical accelerations of 10 m/s^2); the
    settled start has its heave states at rest.  (In straight running the MB keeps a small lateral
    limit cycle, roll rate about 0.03 rad/s, with RK4 at 0.5, 1 and 2 ms alike: not settled away.)"""
    plant = CommonRoadPlant("commonroad-mb", speed=35.0)
    from vehiclemodels.init_mb import init_mb
    raw = np.array(init_mb([0, 0, 0, 35.0, 0, 0, 0], plant.p), float)
    settled = plant.reset(Start(speed=35.0))
    assert settled[0] == settled[1] == settled[4] == 0.0
    heave = [11, 12, 16, 17, 21, 22]        # z and z-velocity of the sprung mass and both axles
    assert np.abs(plant._f(raw, 0.0)[heave]).max() > 5.0
    assert np.abs(plant._f(settled, 0.0)[heave]).max() < 2e-3


def test_rear_steer_and_bank_are_refused():
    plant = CommonRoadPlant("commonroad-st", speed=30.0)
    x = plant.reset(Start(speed=30.0))
    cmd = np.zeros(8)
    cmd[5] = 0.01
    with pytest.raises(ValueError, match="rear wheels"):
        plant.step(x, cmd, 0.05)
    with pytest.raises(ValueError, match="no road bank"):
        plant.step(x, np.zeros(8), 0.05, V.Environment(bank=0.1))


def test_bridge_cornering_stiffness_is_the_magic_formula_slope():
    """C_alpha: the mean over the axles of CommonRoad's own lateral force slope at the static load
    per tire, by central differences of its formula (independent of the closed form used)."""
    import vehiclemodels.utils.tire_model as tm
    p = commonroad_parameters("bmw_320i")
    g, l = 9.81, p.a + p.b
    loads = ((p.m_s * g * p.b / l + p.m_uf * g) / 2, (p.m_s * g * p.a / l + p.m_ur * g) / 2)
    h = 1e-6
    slopes = [-(tm.formula_lateral(h, 0, fz, p.tire)[0] - tm.formula_lateral(-h, 0, fz, p.tire)[0]) / (2 * h)
              for fz in loads]
    assert slopes[0] == pytest.approx(64.1e3, rel=2e-3) and slopes[1] == pytest.approx(53.4e3, rel=2e-3)
    assert commonroad_entries("bmw_320i")["C_alpha"][0] == pytest.approx(np.mean(slopes), rel=1e-6)


def test_shipped_file_is_the_bridge_output():
    """Regenerate on purpose: latstab commonroad-vehicle bmw_320i --out data/vehicles/commonroad_bmw_320i.toml"""
    assert (DATA / "commonroad_bmw_320i.toml").read_text() == commonroad_vehicle_toml("bmw_320i")
    p = V.load_vehicle("commonroad_bmw_320i")
    assert p.h_ra == 0.0 and p.tire_model == "pacejka_load"
    # the whole car's CoG height from the parts, against CommonRoad's own HCG (its data disagree by 8 mm)
    assert p.h_cg == pytest.approx(commonroad_parameters("bmw_320i").h_cg, abs=0.01)
    raw = tomllib.loads((DATA / "commonroad_bmw_320i.toml").read_text())
    assert all(entry["source"] for key, entry in raw.items() if isinstance(entry, dict))


@pytest.mark.parametrize("kind", ["commonroad-st", "commonroad-std"])
def test_single_track_report_balances_the_librarys_own_derivatives(kind):
    """The reported per-wheel forces and loads against CommonRoad's own right-hand side (the oracle):
    yaw I_z r' = a F_yf - b F_yr and side-slip m v (beta' + r) = F_yf + F_yr (the std model at zero
    steer and side-slip, where its longitudinal forces drop out of both), the loads summing to m g and
    balancing the pitch moment of the acceleration, and (std) the wheel slips from the wheel speeds."""
    plant = CommonRoadPlant(kind, speed=30.0)
    p = plant.p
    g = 9.81
    if kind == "commonroad-st":
        states = [[0, 0, 0.03, 29.0, 0, 0.2, 0.01], [0, 0, -0.02, 31.0, 0, -0.1, 0.02]]
    else:          # steer 0, side-slip 0: the std model's F_x terms vanish from r' and beta'
        states = [[0, 0, 0.0, 29.0, 0, 0.2, 0.0, 29.5 / p.R_w, 28.8 / p.R_w],
                  [0, 0, 0.0, 31.0, 0, -0.15, 0.0, 30.6 / p.R_w, 31.4 / p.R_w]]
    for x in states:
        x = np.array(x, float)
        f = plant._f(x, x[2])                  # the library's derivative, the steer held
        rep = plant.report(x)
        Fyf, Fyr = rep["F_y_fl"] + rep["F_y_fr"], rep["F_y_rl"] + rep["F_y_rr"]
        v, r = x[3], x[5]
        assert p.I_z * f[5] == pytest.approx(p.a * Fyf - p.b * Fyr, rel=1e-9, abs=1e-6)
        assert p.m * v * (f[6] + r) == pytest.approx(Fyf + Fyr, rel=1e-9, abs=1e-6)
        a_long = plant.k_v * (plant.speed - v * math.cos(x[6]))
        Fzf, Fzr = rep["F_z_fl"] + rep["F_z_fr"], rep["F_z_rl"] + rep["F_z_rr"]
        assert Fzf + Fzr == pytest.approx(p.m * g, rel=1e-12)
        assert p.a * Fzf - p.b * Fzr == pytest.approx(-p.m * a_long * p.h_s, rel=1e-9)
        assert rep["F_y_fl"] == rep["F_y_fr"] and rep["F_z_rl"] == rep["F_z_rr"]
        if kind == "commonroad-std":
            # sigma = (R_w omega - v_wheel) / v_wheel, the wheel-centre speed v (zero steer and side-slip)
            assert rep["sigma_fl"] == pytest.approx((p.R_w * x[7] - v) / v, rel=1e-9)
            assert rep["sigma_rr"] == pytest.approx((p.R_w * x[8] - v) / v, rel=1e-9)
            # the slip angles of the kinematics: alpha_f = atan(a r / v) (ISO; reported as its negative)
            assert rep["alpha_fl"] == pytest.approx(-math.atan(p.a * r / v), rel=1e-12)
            assert rep["alpha_rr"] == pytest.approx(-math.atan(-p.b * r / v), rel=1e-12)
        else:
            assert rep["alpha_fl"] == pytest.approx(x[2] - x[6] - p.a * r / v, rel=1e-12)
            assert rep["alpha_rl"] == pytest.approx(p.b * r / v - x[6], rel=1e-12)
            assert math.isnan(rep["sigma_fl"])


@pytest.mark.parametrize("kind", ["commonroad-st", "commonroad-std", "commonroad-mb"])
def test_adapter_steps_measures_and_limits_as_the_library_would(kind):
    """The adapter's RK4 step against SciPy's integration of the library's own right-hand side, every
    measured quantity present, the speed loop acting on the forward speed v cos(beta) (the
    single-track model, whose v' is the acceleration asked for), and a given steering-rate limit on
    both sides."""
    from scipy.integrate import solve_ivp
    from vehicle.plant_interface import MEASURED
    plant = CommonRoadPlant(kind, speed=30.0, steering_rate_max=0.3)
    assert (plant.p.steering.v_min, plant.p.steering.v_max) == (-0.3, 0.3)
    x = plant.reset(Start(speed=29.0, v_y=0.4, r=0.05, steer=0.01))
    assert set(MEASURED) <= set(plant.measure(x))
    delta_cmd = 0.013       # the servo's rate (delta_cmd - delta) / tau = 0.15 rad/s stays below the limit: smooth
    cmd = np.zeros(8)
    cmd[1] = cmd[3] = delta_cmd
    got = plant.step(x, cmd, 0.02)
    ref = solve_ivp(lambda t, y: plant._f(y, delta_cmd), (0.0, 0.02), x, rtol=1e-11, atol=1e-11, method="DOP853")
    assert np.allclose(got, ref.y[:, -1], rtol=1e-5, atol=1e-6)   # the wheel modes are stiff: RK4 to about 1e-6
    if kind == "commonroad-st":       # its speed derivative is the acceleration input itself
        v, beta = x[3], x[6]
        assert beta != 0.0
        assert plant._f(x, x[2])[3] == pytest.approx(plant.k_v * (plant.speed - v * math.cos(beta)), rel=1e-12)


def test_mb_report_is_what_the_librarys_own_tire_calls_receive(steady_turns, monkeypatch):
    """The multi-body report restates vehicle_dynamics_mb's wheel kinematics: its slip angle, slip,
    camber and load per wheel, and the lateral force, are the arguments and result of the library's
    own formula_lateral_comb calls (recorded while it computes its derivative), in ISO signs and
    wheel names (CommonRoad's left is latstab's right)."""
    import vehiclemodels.utils.tire_model as tm
    from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb
    plant, x, _ = steady_turns["commonroad-mb"]
    x = np.array(x, float)
    x[10] += 0.4                                   # side-slip velocity
    x[23:27] *= (1.02, 0.99, 1.01, 0.97)           # wheel speeds off the rolling speed: nonzero slips
    calls, real = [], tm.formula_lateral_comb

    def record(kappa, alpha, gamma, mu_y, F_z, F0_y, p):
        out = real(kappa, alpha, gamma, mu_y, F_z, F0_y, p)
        calls.append((kappa, alpha, F_z, out))
        return out
    monkeypatch.setattr(tm, "formula_lateral_comb", record)
    vehicle_dynamics_mb(list(x), [0.0, 0.0], plant.p)
    monkeypatch.setattr(tm, "formula_lateral_comb", real)
    assert len(calls) == 4
    rep = plant.report(x)
    for (kappa, alpha, F_z, F_y), wheel in zip(calls, ("fr", "fl", "rr", "rl")):   # LF, RF, LR, RR
        assert rep[f"alpha_{wheel}"] == pytest.approx(-alpha, rel=1e-12, abs=1e-15), wheel
        assert rep[f"sigma_{wheel}"] == pytest.approx(-kappa, rel=1e-12, abs=1e-15), wheel
        assert rep[f"F_z_{wheel}"] == pytest.approx(F_z, rel=1e-12), wheel
        assert rep[f"F_y_{wheel}"] == pytest.approx(F_y, rel=1e-12), wheel
    assert len({round(rep[f"alpha_{w}"], 9) for w in ("fl", "fr", "rl", "rr")}) == 4   # every wheel its own
