"""Plants and controllers latstab did not write: user classes as module:attr through run, compare,
regress and sweep; divergence ends a run; missing metrics stay missing; CommonRoad closed loops."""
import math
import textwrap

import numpy as np
import pandas as pd
import pytest

from comparison.cli import main
from comparison.closed_loop import run_closed_loop
from comparison.metrics import trajectory_metrics
from comparison.plants import make_plant
from vehicle.scenarios import load_scenario

PLANT = "comparison.user_example:BicyclePlant"
CTRL = "comparison.user_example:LQRController"
SC = "dallara_overtake_nominal"


def test_user_plant_and_controller_through_run_and_compare(tmp_path, capsys):
    assert main(["run", SC, "--plant", PLANT, "--controller", CTRL, "--steps", "12", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "lqr-example on user example: linear bicycle" in out
    traj = pd.read_csv(tmp_path / SC / "trajectory_lqr-example.csv", index_col="t")
    assert len(traj) == 12 and traj.RI.isna().all() and traj.alpha_fl.notna().all()
    assert main(["compare", SC, "--controllers", "realtime", CTRL, "--plant", PLANT, "--steps", "12",
                 "--every", "0", "--out-dir", str(tmp_path / "c")]) == 0
    table = pd.read_csv(tmp_path / "c" / SC / "metrics.csv", index_col="controller")
    assert list(table.index) == ["realtime", CTRL]
    # the plant reports no RI: missing, not 0
    assert table.max_abs_RI.isna().all() and table.violations_RI.isna().all()
    assert (table.not_optimal == 0).all() and (table.rms_e_y > 0).all()


def test_user_plugins_through_regress(tmp_path, capsys):
    args = [SC, "--steps", "10", "--controller", CTRL, "--plant", PLANT, "--golden-dir", str(tmp_path)]
    assert main(["regress", *args, "--update"]) == 0
    path = tmp_path / f"{SC}__comparison.user_example-LQRController__comparison.user_example-BicyclePlant.csv"
    assert path.exists()
    assert main(["regress", *args]) == 0
    # a changed weight moves the LQR's gain: seen as a regression
    assert main(["regress", *args, "--set", "R=2000"]) == 1
    assert "REGRESSION" in capsys.readouterr().out


def test_user_plugins_through_sweep(tmp_path):
    from comparison.sweep import load_sweep, read_results, run_sweep
    f = tmp_path / "plugins.toml"
    f.write_text(textwrap.dedent(f"""
        scenario = "{SC}"
        controllers = ["realtime", "{CTRL}"]
        steps = 10
        plant = "{PLANT}"
        [grid]
        "run.speed" = [45.0, 50.0]
    """))
    spec = load_sweep(f)
    assert len(spec["runs"]) == 4 and all(r["plant"] == PLANT for r in spec["runs"])
    counts = run_sweep(spec, tmp_path / "out", workers=1)
    assert counts["ran"] == 4 and counts["errors"] == 0
    rows = read_results(tmp_path / "out")
    assert set(rows.controller) == {"realtime", CTRL} and (rows.status == "ok").all()
    assert rows.max_abs_RI.isna().all()
    # --plant overrides the file's plant (and gives other run ids)
    other = load_sweep(f, plant="latstab")
    assert {r["plant"] for r in other["runs"]} == {"latstab"}
    assert not {r["run_id"] for r in other["runs"]} & {r["run_id"] for r in spec["runs"]}


def test_a_spinning_plant_ends_the_run_as_diverged(tmp_path, capsys):
    """Negative cornering stiffness: the tires push the wrong way and the car spins."""
    f = tmp_path / "spin.toml"
    f.write_text(open(load_scenario(SC).path).read() + f'\n[plant]\nkind = "{PLANT}"\noptions = {{ stiffness_scale = -0.5 }}\n')
    sc = load_scenario(f)
    df = run_closed_loop(sc, "realtime")
    assert df.attrs["status"] == "diverged" and "spin" in df.attrs["diverged_reason"]
    k = df.attrs["diverged_at_step"]
    assert 0 < k < sc.steps and len(df) == k and df.attrs["diverged_at_t"] == pytest.approx(k * sc.dt)
    m = trajectory_metrics(df, sc)
    assert m["run_status"] == "diverged" and m["diverged_at_t"] == pytest.approx(k * sc.dt)
    assert main(["run", str(f), "--out-dir", str(tmp_path / "o")]) == 1
    assert "DIVERGED at t =" in capsys.readouterr().out


def test_a_nan_from_a_users_plant_is_divergence_not_a_warning(tmp_path, monkeypatch):
    (tmp_path / "nan_plant.py").write_text(textwrap.dedent("""
        import math
        from comparison.user_example import BicyclePlant

        class NanPlant(BicyclePlant):
            def __init__(self, scenario, vehicle):
                super().__init__(scenario, vehicle)
                self.k = 0

            def step(self, state, command, dt, env=None):
                self.k += 1
                out = super().step(state, command, dt, env)
                if self.k == 5:
                    out[3] = math.nan
                return out
    """))
    monkeypatch.chdir(tmp_path)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        df = run_closed_loop(load_scenario(SC), "realtime", plant="nan_plant:NanPlant", steps=20)
    assert df.attrs["status"] == "diverged" and df.attrs["diverged_at_step"] == 5
    assert "not finite (v_y)" in df.attrs["diverged_reason"]


@pytest.mark.parametrize("spec, message", [
    ("no_such_module_xyz:Plant", "cannot import module"),
    ("comparison.user_example:Nope", "has no attribute"),
    ("comparison.user_example:math", "is not callable"),
])
def test_bad_plugin_specs_are_one_line_errors(spec, message, capsys):
    assert main(["run", SC, "--plant", spec, "--steps", "2"]) == 2
    err = capsys.readouterr().err
    assert message in err and spec in err and len(err.strip().splitlines()) == 1


def test_plant_tire_follows_the_vehicle_file():
    """A vehicle file that says Pacejka gets a Pacejka plant (it was Dugoff whatever the file said)."""
    from vehicle.tires import PacejkaTire
    sc = load_scenario("bmw_overtake")
    assert sc.vehicle.tire_model == "pacejka_load"
    plant = make_plant(sc, "latstab")
    assert isinstance(getattr(plant, "inner", plant).tire, PacejkaTire)       # behind the scenario's servo


pytest.importorskip("vehiclemodels")


@pytest.mark.parametrize("scenario", ["bmw_overtake", "bmw_double_lane_change"])
@pytest.mark.parametrize("plant", ["commonroad-mb", "commonroad-std"])
def test_commonroad_closed_loops_complete(scenario, plant):
    sc = load_scenario(scenario)
    df = run_closed_loop(sc, "realtime", plant=plant)
    m = trajectory_metrics(df, sc)
    assert df.attrs["status"] == "completed" and m["not_optimal"] == 0
    # every checkpoint passed within 5 cm, the line held within 10 cm
    cps = [v for k, v in m.items() if k.startswith("checkpoint_error_")]
    assert len(cps) == len(sc.reference["checkpoints"]) and max(abs(v) for v in cps) < 0.05
    assert m["max_abs_e_y"] < 0.1
    assert math.isnan(m["max_abs_RI"]) == (plant == "commonroad-std")
    # the plant's servo angle comes back as what the wheels do, lagging the command
    assert "applied_steer_fl" in df and not np.allclose(df.applied_steer_fl, df.steer_fl)
    if plant == "commonroad-mb":
        # the kinematic identity dy/dt = u sin(psi) + v_y cos(psi) at the closed loop's 50 ms sampling
        # (trapezoid): v_y is the point the position moves with (it was 0.122 m/s with the unsprung blend)
        x, y, psi, u, v = (df[c].to_numpy() for c in ("x", "y", "psi", "u", "v_y"))
        wx, wy = u * np.cos(psi) - v * np.sin(psi), u * np.sin(psi) + v * np.cos(psi)
        ex = np.diff(x) / sc.dt - 0.5 * (wx[1:] + wx[:-1])
        ey = np.diff(y) / sc.dt - 0.5 * (wy[1:] + wy[:-1])
        lateral = -np.sin(psi[:-1]) * ex + np.cos(psi[:-1]) * ey
        assert np.abs(lateral).max() <= 0.01


def test_a_commonroad_plant_runs_the_flat_curve_and_refuses_wheel_torques():
    curve = load_scenario("bmw_curve_06g")
    df = run_closed_loop(curve, "realtime", plant="commonroad-std", steps=120)
    assert df.attrs["status"] == "completed" and df.e_y.abs().max() < 0.1
    with pytest.raises(ValueError, match="cannot apply torque_fl, torque_fr, torque_rl, torque_rr"):
        run_closed_loop(load_scenario("ev_torque_vectoring"), "realtime", plant="commonroad-mb", steps=2)
    with pytest.raises(ValueError, match="no road bank"):
        run_closed_loop(load_scenario("oval_30"), "realtime", plant="commonroad-st", steps=2)
