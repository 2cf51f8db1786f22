"""Scenario files, the closed loop and the CLI commands built on them."""
import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import vehicle as V
from comparison.cli import main
from comparison.closed_loop import LineRef, run_closed_loop
from vehicle.scenarios import ScenarioFileError, load_scenario, shipped_scenarios

DATA = Path(str(resources.files("latstab_data"))) / "scenarios"


def test_shipped_scenarios_load_with_the_papers_numbers():
    assert {"ev_torque_vectoring", "dallara_overtake_nominal", "dallara_overtake_bank23",
            "dallara_overtake_state_error5"} <= set(shipped_scenarios())
    ev = load_scenario("ev_torque_vectoring")
    assert (ev.settings.N, ev.dt, ev.steps, ev.reference["delta_d"]) == (10, 0.1, 250, 0.15)
    assert ev.speed == pytest.approx(80 / 3.6) and ev.torque == (0, 0, 100, 100) and ev.omega == 53.0
    d = load_scenario("dallara_overtake_bank23")
    assert (d.settings.N, d.dt, d.steps, d.speed, d.bank) == (50, 0.05, 140, 50.0, 0.4)
    assert d.reference["checkpoints"] == ((150.0, -3.0), (350.0, 0.0))
    assert load_scenario("dallara_overtake_state_error5").state_error == 0.05


@pytest.mark.parametrize("pattern, replacement, key", [
    (r"^steps = 140", "steps = 0", "run.steps"),
    (r"^speed = 50.0", "speed = 0.5", "run.speed"),
    (r"^steps = 140", "steps = 140\nbanking = 0.1", "run.banking"),
    (r"^N = 50", "N = 50\nhorizon = 3", "controller.horizon"),
    (r"^checkpoints = .*$", "checkpoints = [[150.0, -3.0], [100.0, 0.0]]", "reference.checkpoints"),
    (r'^kind = "checkpoints"', 'kind = "waypoints"', "reference.kind"),
    (r"^Q = .*$", "Q = [1.0, 2.0]", "controller.Q"),
    (r"^R = .*$", "R = [1.0, 2.0]", "controller.R"),
    (r'^path = "smooth"', 'path = "spline"', "reference.path"),
    (r'^path = "smooth"', 'path = "paper"', "reference.path"),   # the 5-state model's option
    (r"^steps = 140", "steps = 140\n[initial]\ntrim = 1", "initial.trim"),
])
def test_bad_scenario_fields_name_file_key_reason(tmp_path, pattern, replacement, key):
    text = (DATA / "dallara_overtake_nominal.toml").read_text()
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.M)
    assert n == 1
    path = tmp_path / "bad.toml"
    path.write_text(new)
    with pytest.raises(ScenarioFileError) as err:   # at load time, not later in a solver
        load_scenario(path)
    assert str(path) in str(err.value) and f"'{key}'" in str(err.value), str(err.value)


def test_line_reference_errors():
    line = LineRef(0.0, 0.0, np.arctan2(-3.0, 150.0))
    e_y, e_psi = line.errors(150.0, -3.0, line.psi)
    assert abs(e_y) < 1e-12 and e_psi == 0.0
    e_y, _ = line.errors(0.0, 1.0, 0.0)
    assert e_y == pytest.approx(np.cos(line.psi))


def test_road_trims_off_the_anchors_are_the_trims_from_every_start():
    """The reference's trims between the anchor curvatures continue from the nearer anchor; they are
    the same roots trim() finds from its every start, in whatever order they are asked for."""
    from comparison.closed_loop import ANCHOR_KAPPA, _road_trim
    from vehicle.trim import trim
    p = V.load_vehicle("dallara_av21")
    tire = V.make_tire(p)
    kappas = [round(float(k), 10) for k in np.linspace(-2.7, 3.3, 23) * ANCHOR_KAPPA]
    _road_trim.cache_clear()
    for order in (kappas, kappas[::-1]):
        for kappa in order:
            cont, full = _road_trim(p, tire, 48.0, kappa, 0.05), trim(p, tire, 48.0, 0.05, kappa)
            assert (cont.v_y, cont.phi, cont.steer) == pytest.approx((full.v_y, full.phi, full.steer), abs=1e-10)
        _road_trim.cache_clear()


def test_closed_loop_is_deterministic_and_complete():
    sc = load_scenario("dallara_overtake_nominal")
    a = run_closed_loop(sc, "realtime", steps=30)
    b = run_closed_loop(sc, "realtime", steps=30)
    cols = ["x", "y", "psi", "v_y", "r", "phi", "steer_fl", "alpha_fl", "F_z_rr", "RI", "r_d", "e_y",
            "margin_rear_slip", "margin_yaw_rate", "solve_time", "status"]
    assert all(c in a for c in cols)
    assert np.array_equal(a[["x", "y", "steer_fl"]].to_numpy(), b[["x", "y", "steer_fl"]].to_numpy())
    assert a.attrs["scenario"] == sc.name and a.attrs["controller"] == "realtime"
    assert a.index[1] == pytest.approx(0.05) and (a.status == "optimal").all()
    # the car heads for the first checkpoint (y -> -3)
    assert a.y.iloc[-1] < -0.3


def test_state_error_scales_the_model_states_not_the_position():
    # the controller's model states (e_y, e_psi, v_y, r, phi, phi_dot) are 95 % of the truth
    from vehicle.models import model_state
    sc = load_scenario("dallara_overtake_state_error5")
    seen = []

    class Spy:
        name = "spy"

        def __init__(self):
            from comparison.controllers import make_controller
            self.inner = make_controller("realtime", sc)

        def step(self, x, W, x_ref, **ref):
            seen.append((x.copy(), ref["y_ref"], ref["psi_ref"]))
            return self.inner.step(x, W, x_ref, **ref)

    df = run_closed_loop(sc, Spy(), steps=40)
    x_seen, y_ref, psi_ref = seen[-1]
    true = df.iloc[-1]
    lin = V.linear_model(sc.vehicle, V.operating_point(sc.vehicle, x_seen, np.zeros(8), V.make_tire(sc.vehicle)),
                         actuators=sc.settings.actuators, path=True)
    got = model_state(sc.vehicle, x_seen, lin, y_ref=y_ref, psi_ref=psi_ref)
    states = dict(zip(lin.states, got))
    assert states["e_y"] == pytest.approx(0.95 * true.e_y, rel=1e-9)
    assert states["v_y"] == pytest.approx(0.95 * true.v_y, rel=1e-12)
    assert states["r"] == pytest.approx(0.95 * true.r, rel=1e-12)


@pytest.mark.parametrize("name, within", [("dallara_overtake_nominal", 0.005), ("dallara_overtake_state_error5", 0.035),
                                          ("dallara_overtake_bank23", 0.09)])
def test_dallara_overtakes_meet_the_checkpoints(name, within):
    from comparison.metrics import trajectory_metrics
    sc = load_scenario(name)
    m = trajectory_metrics(run_closed_loop(sc, "realtime"), sc)
    # each checkpoint's y when passing its x (the second one at the 140th step's end), within 1.3 times
    # what is achieved (0.002/0.003, 0.026/0.021, 0.002/0.073 m): a worse controller fails here
    assert abs(m["checkpoint_error_1"]) < within and abs(m["checkpoint_error_2"]) < within
    if sc.bank == 0:
        assert m["max_abs_alpha"] <= 0.1 + 1e-12             # every tire, on the nonlinear plant
    assert m["violations_rear_slip"] == 0 and m["not_optimal"] == 0


def test_lines_reference_keeps_the_straight_segments(tmp_path):
    text = (DATA / "dallara_overtake_nominal.toml").read_text().replace('path = "smooth"', 'path = "lines"')
    path = tmp_path / "lines.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.reference["path"] == "lines" and "track" not in sc.reference
    df = run_closed_loop(sc, "realtime", steps=10)
    # e_y is measured from the straight line (0, 0) -> (150, -3)
    line = LineRef(0.0, 0.0, np.arctan2(-3.0, 150.0))
    row = df.iloc[-1]
    assert row.e_y == pytest.approx(line.errors(row.x, row.y, row.psi)[0], abs=1e-12)


def test_state_error_and_noise_change_what_the_controller_sees():
    sc = load_scenario("dallara_overtake_nominal")
    nominal = run_closed_loop(sc, "realtime", steps=20)
    err = run_closed_loop(load_scenario("dallara_overtake_state_error5"), "realtime", steps=20)
    noisy = run_closed_loop(sc, "realtime", steps=20, noise={"v_y": 0.05}, seed=1)
    assert not np.allclose(nominal.steer_fl, err.steer_fl)
    assert not np.allclose(nominal.steer_fl, noisy.steer_fl)


def test_scenarios_and_solve_commands(capsys):
    assert main(["scenarios"]) == 0
    assert "dallara_overtake_bank23" in capsys.readouterr().out
    assert main(["solve", "ev_torque_vectoring", "--step", "3"]) == 0
    out = capsys.readouterr().out
    assert "Ipopt: optimal" in out and "torque_rl" in out
    assert main(["solve", "ev_torque_vectoring", "--step", "999"]) == 2
    assert "--step must be in" in capsys.readouterr().err
    assert main(["solve", "no_such_scenario", "--step", "1"]) == 2
    assert "no shipped scenario" in capsys.readouterr().err


def test_crosscheck_command_prints_table_and_writes_plots(tmp_path, capsys):
    rc = main(["crosscheck", "ev_torque_vectoring", "--steps", "12", "--every", "3", "--out-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and "all scenarios agree" in out and "max_du_scaled" in out
    for f in ("agreement.png", "timing.png", "trajectory.png", "crosscheck.csv"):
        assert (tmp_path / "ev_torque_vectoring" / f).stat().st_size > 1000


def test_oval_starts_in_trim_and_tracks_the_centre_line():
    sc = load_scenario("oval_30")
    assert sc.reference["track"].length == pytest.approx(2414, abs=1)
    df = run_closed_loop(sc, "realtime", steps=40)
    assert (df.status == "optimal").all()
    assert abs(df.e_y.iloc[0]) < 1e-9 and df.e_y.abs().max() < 0.5
    assert df.bank.iloc[0] == pytest.approx(np.radians(9)) and df.trim_alpha.iloc[0] > 0
    assert df.s.iloc[-1] == pytest.approx(39 * 0.05 * 30.0, rel=0.01)


def test_bank_scenario_reports_road_demand_beside_controller_slip():
    from comparison.metrics import trajectory_metrics
    sc = load_scenario("dallara_overtake_bank23")
    assert sc.vehicle.alpha_max == 0.2                    # vehicle_changes applied
    m = trajectory_metrics(run_closed_loop(sc, "realtime", steps=30), sc)
    # oracle: the rear axle carries m g sin(bank) l_f / l across the bank, linear tires
    p = sc.vehicle
    closed_form = p.m * 9.81 * np.sin(sc.bank) * p.l_f / (p.l_f + p.l_r) / (2 * p.C_alpha)
    assert m["straight_line_alpha"] == pytest.approx(closed_form, rel=0.02)
    # the overtake's curved line across the bank demands more than the straight line
    assert m["road_demand_alpha"] > m["straight_line_alpha"] and m["controller_added_alpha"] >= 0


def test_speed_is_a_plant_state_unless_held(tmp_path):
    text = (DATA / "ev_torque_vectoring.toml").read_text().replace("steps = 250", "steps = 250\nhold_speed = false")
    path = tmp_path / "free.toml"
    path.write_text(text)
    free = run_closed_loop(load_scenario(path), "realtime", steps=15)
    held = run_closed_loop(load_scenario("ev_torque_vectoring"), "realtime", steps=15)
    assert held.u.nunique() == 1
    assert abs(free.u.iloc[-1] - free.u.iloc[0]) > 1e-4     # the wheels' net force changes u


def test_solve_passes_ipopt_options(capsys):
    assert main(["solve", "ev_torque_vectoring", "--step", "2", "--ipopt", "max_iter=1"]) == 1
    assert "iteration_limit" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["solve", "ev_torque_vectoring", "--step", "2", "--ipopt", "tol"])
    assert exc.value.code == 2 and "--ipopt" in capsys.readouterr().err


def test_ev_asking_for_too_much_yaw_settles_on_the_rear_slip_bound():
    from comparison.metrics import trajectory_metrics
    sc = load_scenario("ev_torque_vectoring_limit")
    df = run_closed_loop(sc, "realtime", steps=150)
    m = trajectory_metrics(df, sc)
    assert m["binding_constraint"] == "rear_slip" and m["not_optimal"] == 0
    assert df.r.iloc[-1] < 0.8 * df.r_d.iloc[-1]                  # it does not get the yaw it asked for
    # the limits hold on the plant: the controller aims 1 % inside (constraint_margin), which covers
    # its linear model's mismatch at this limit
    assert m["worst_rear_slip"] == 0.0 and m["violations_rear_slip"] == 0
    assert m["max_abs_RI"] <= sc.vehicle.RI_max
    # wheel slip recomputed here from the wheel speeds: (R w - v)/max(R w, v) at each rear wheel
    # centre (v = u - s r; the rear wheels do not steer), within lambda_max, as the metric says
    p = sc.vehicle
    for w, s in (("rl", p.t_r / 2), ("rr", -p.t_r / 2)):
        v, Rw = df.u - s * df.r, p.R_w * df[f"omega_{w}"]
        assert ((Rw - v) / np.maximum(Rw, v)).abs().max() <= p.lambda_max, w
    assert m["worst_wheel_slip"] == 0.0 and m["max_wheel_slip"] <= p.lambda_max
    # riding the bound: OSQP alone stalls on these QPs; the compiled dual active set solves them
    # exactly, and without the kernel qpOASES rescues them
    from realtime import kernel
    if kernel.available():
        assert (df.phase == "dual").sum() > 20 and not df["flags"].str.contains("rescued").any()
    else:
        assert df["flags"].str.contains("rescued").any()


def test_osqp_alone_drives_the_overtake_as_the_shipped_controller_does():
    sc = load_scenario("dallara_overtake_nominal")
    alone = run_closed_loop(sc, "realtime-osqp-only", steps=30)
    shipped = run_closed_loop(sc, "realtime", steps=30)
    assert set(alone.phase) <= {"hard", "soft"} and (alone.status == "optimal").all()
    from realtime import kernel
    if kernel.available():                                                    # no OSQP needed here
        assert set(shipped.phase) <= {"unconstrained", "dual", "active-set"}
    # OSQP at its 1e-7 tolerance and the exact methods: the same steering to well within a microradian
    assert np.abs(alone.steer_fl - shipped.steer_fl).max() < 1e-6
    assert np.abs(alone.y - shipped.y).max() < 1e-6


def test_trajectory_linearization_settles_the_ev_as_the_paper_mode_does():
    # the LTV mode once flip-flopped here: a first plan that needed slack (the wheels start 6 %
    # slow) was linearized along, at wheel speeds beyond the slip band, and every plan after it was
    # wilder; it now falls back to the paper mode for such a step
    sc = load_scenario("ev_torque_vectoring")
    ltv = run_closed_loop(sc, "realtime-trajectory", steps=40)
    paper = run_closed_loop(sc, "realtime", steps=40)
    assert (ltv.status == "optimal").all()
    d = np.diff(ltv.r.iloc[-15:].to_numpy())
    assert np.all(np.sign(d[1:]) == np.sign(d[:-1]))                 # settling, not flip-flopping
    assert abs(ltv.r.iloc[-1] - paper.r.iloc[-1]) < 0.05 * abs(paper.r.iloc[-1])
    assert ltv.cost.iloc[5:].max() < 10 * paper.cost.iloc[5:].max()
