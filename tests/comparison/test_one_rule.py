"""One rule per value wherever it is given, and the bad inputs that used to pass silently, mislead or
end in a traceback: each ends in one line naming the file or option, the field and the reason (or,
for a sweep, before its first run)."""
from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

from comparison.cli import main
from comparison.closed_loop import ReferenceGenerator, initial_actuation, start_condition
from comparison.controllers import make_controller
from comparison.sweep import SweepFileError, load_sweep, plugin_sha
from vehicle.scenarios import load_scenario

from .test_bad_inputs import one_line_error

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data"
MOD = "tests.comparison.misbehaving"


def _scenario(tmp_path, base: str, extra: str = "", name: str = "mine", replace=()) -> Path:
    text = (DATA / "scenarios" / f"{base}.toml").read_text()
    text = re.sub(r'^name = ".*"', f'name = "{name}"', text, count=1, flags=re.M)
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    f = tmp_path / f"{name}.toml"
    f.write_text(text + "\n" + textwrap.dedent(extra))
    return f


# --- the steering-rate limit: one bound wherever it is given -------------------------------------

@pytest.mark.parametrize("where, text, field", [
    ("actuators", "steer_time_constant = 0.02\n", "actuators.steer_rate_max"),
    ("plant", 'vehicle = "bmw_320i"\n', "plant.steering_rate_max"),
])
@pytest.mark.parametrize("value, ok", [(50.0, False), (10.5, False), (10.0, True), (0.4, True)])
def test_the_steering_rate_limit_is_the_same_in_actuators_and_plant(tmp_path, capsys, where, text, field, value, ok):
    key = "steer_rate_max" if where == "actuators" else "steering_rate_max"
    f = _scenario(tmp_path, "bmw_overtake", replace=[(text, text + f"{key} = {value}\n")])
    if ok:
        load_scenario(f)
        return
    assert main(["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")]) == 2
    err = one_line_error(capsys, f, field, str(value))
    assert "less than or equal to 10" in err or "(0, 10]" in err


def test_a_plant_that_cannot_apply_the_controllers_torques_is_refused_from_the_option(capsys, tmp_path):
    assert main(["run", "ev_torque_vectoring", "--plant", "commonroad-mb", "--steps", "2",
                 "--out-dir", str(tmp_path)]) == 2
    one_line_error(capsys, "commonroad-mb", "cannot apply torque_fl", "torque_vectoring")


@pytest.mark.parametrize("plant", ["commonroad-st", "commonroad-std", "commonroad-mb"])
def test_a_commonroad_plant_on_a_banked_oval_is_refused_not_a_divergence(capsys, tmp_path, plant):
    assert main(["run", "oval_45", "--plant", plant, "--steps", "2", "--out-dir", str(tmp_path)]) == 2
    one_line_error(capsys, plant, "has no road bank")


@pytest.mark.parametrize("front, rear, ok", [(6.4e6, 5.3e4, False), (5.3e4, 6.4e6, False), (2.0e5, 1.9e5, True),
                                             (1.0e6, 1.0e5, True), (1.0e6, 0.99e5, False)])
def test_per_axle_stiffness_ratios_beyond_ten_are_refused(tmp_path, capsys, front, rear, ok):
    f = _scenario(tmp_path, "dallara_overtake_nominal", f"[vehicle_changes]\nC_alpha_f = {front}\nC_alpha_r = {rear}\n")
    if ok:
        load_scenario(f)
        return
    assert main(["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")]) == 2
    one_line_error(capsys, f, "vehicle_changes", "within [1/10, 10]")


# --- an API step: never optimal for an actuation beyond the actuators ------------------------------

@pytest.mark.parametrize("name", ["bmw_curve_06g", "bmw_curve_06g_rate_unaware", "ev_torque_vectoring",
                                  "dallara_overtake_nominal"])
@pytest.mark.parametrize("kind", ["realtime", "cftoc"])
@pytest.mark.parametrize("bad", [1e30, -1e30, math.nan, 2.0])
def test_an_actuation_beyond_the_actuators_is_refused_in_every_configuration(name, kind, bad):
    import vehicle as V
    sc = load_scenario(name)
    ctrl = make_controller(kind, sc)
    plant = V.Plant(sc.vehicle, V.make_tire(sc.vehicle, None), V.Environment())
    m = plant.measure(plant.reset(start_condition(sc), V.Environment()))
    x = np.array([m[n] for n in V.plant_states(sc.vehicle)])
    ref = ReferenceGenerator(sc)(m)
    W = initial_actuation(sc)
    act = W.copy()
    act[1] = bad
    with pytest.raises(ValueError, match=r"actuation steer_fl = .* beyond|actuation .*finite") as info:
        ctrl.step(x, W, ref["x_ref"], bank=ref["bank"], kappa=ref["kappa"], y_ref=ref["y_ref"],
                  psi_ref=ref["psi_ref"], actuation=act)
    assert "\n" not in str(info.value)


# --- sweeps: plug-ins checked up front, plant options as keys, a plug-in's edit is a new run ---------

def _sweep(tmp_path, body: str) -> Path:
    f = tmp_path / "s.toml"
    f.write_text(textwrap.dedent(body))
    return f


@pytest.mark.parametrize("plant, words", [("nomodule_here:X", "cannot import module 'nomodule_here'"),
                                          (f"{MOD}:no_such_attr", "has no attribute 'no_such_attr'"),
                                          ("nonsense", "plant"),
                                          # a user's plant is also built once, as its runs will build it
                                          (f"{MOD}:HalfPlant", "lacks step, measure, report"),
                                          (f"{MOD}:plant_factory_raises", "PluginBug: cannot build the plant"),
                                          (f"{MOD}:plant_factory_none", "returned None, not a plant")])
def test_a_sweeps_grid_plant_is_checked_when_the_file_is_loaded(tmp_path, plant, words):
    f = _sweep(tmp_path, f"""
        scenario = "dallara_overtake_nominal"
        controllers = ["realtime"]
        steps = 4
        [grid]
        plant = ["latstab", "{plant}"]
    """)
    with pytest.raises(SweepFileError, match=re.escape(words)) as info:
        load_sweep(f)
    assert str(f) in str(info.value) and ("grid.plant[1]" in str(info.value) or f"plant = '{plant}'" in str(info.value))


def test_a_commonroad_plant_on_the_oval_in_a_sweep_is_refused_before_the_first_run(tmp_path):
    f = _sweep(tmp_path, """
        scenario = "oval_45"
        controllers = ["realtime"]
        steps = 4
        [grid]
        plant = ["commonroad-st"]
    """)
    with pytest.raises((SweepFileError, ValueError), match="no road bank"):
        load_sweep(f)


def _bicycle_sweep(tmp_path, steps: int, grid: str) -> Path:
    """A sweep of the realtime controller on the worked example's plant, varying ``grid`` (one line)."""
    return _sweep(tmp_path, f"""
        scenario = "dallara_overtake_nominal"
        controllers = ["realtime"]
        plant = "comparison.user_example:BicyclePlant"
        steps = {steps}
        [grid]
        {grid}
    """)


def test_plant_options_are_sweep_keys_and_reach_the_plant(tmp_path):
    from comparison.sweep import read_results, run_sweep
    f = _bicycle_sweep(tmp_path, 30, '"plant.options.stiffness_scale" = [0.7, 1.0]')
    spec = load_sweep(f)
    assert sorted(r["plant.options.stiffness_scale"] for r in spec["runs"]) == [0.7, 1.0]
    assert len({r["run_id"] for r in spec["runs"]}) == 2
    run_sweep(spec, tmp_path / "out", workers=1)
    rows = read_results(tmp_path / "out").set_index("plant.options.stiffness_scale")
    assert (rows.status == "ok").all()
    # softer tires on the plant than in the model: the same steering turns the car less, the path moves
    assert rows.loc[0.7, "rms_e_y"] != pytest.approx(rows.loc[1.0, "rms_e_y"], rel=1e-3)


@pytest.mark.parametrize("key, value, words", [("plant.options.bogus", "[1.0]", "bogus"),
                                               ("plant.options.1x", "[1.0]", "not a keyword argument name")])
def test_a_plant_option_the_plant_does_not_take_is_refused_up_front(tmp_path, key, value, words):
    f = _bicycle_sweep(tmp_path, 4, f'"{key}" = {value}')
    with pytest.raises((SweepFileError, ValueError), match=re.escape(words)):
        load_sweep(f)


def test_an_edited_plug_in_is_a_new_run(tmp_path, monkeypatch):
    """The run id hashes the plug-in's source file: an edit (not a rename) gives new ids."""
    (tmp_path / "myplug.py").write_text("from comparison.user_example import BicyclePlant as Plant\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    body = """
        scenario = "dallara_overtake_nominal"
        controllers = ["realtime"]
        plant = "myplug:Plant"
        steps = 4
        [grid]
        "run.speed" = [45.0, 50.0]
    """
    before = {r["run_id"] for r in load_sweep(_sweep(tmp_path, body))["runs"]}
    sha = plugin_sha(["myplug:Plant"])
    (tmp_path / "myplug.py").write_text("from comparison.user_example import BicyclePlant as Plant\n# edited\n")
    assert plugin_sha(["myplug:Plant"]) != sha and plugin_sha(["realtime", "latstab"]) == ""
    after = {r["run_id"] for r in load_sweep(_sweep(tmp_path, body))["runs"]}
    assert len(before) == len(after) == 2 and not before & after


def test_an_unreachable_scheduler_is_one_line_in_its_time(tmp_path, capsys, monkeypatch):
    import time

    import comparison.sweep as S
    monkeypatch.setattr(S, "SCHEDULER_TIMEOUT", 1.0)
    t0 = time.monotonic()
    assert main(["sweep", "ci", "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")]) == 2
    assert time.monotonic() - t0 < 30
    one_line_error(capsys, "--scheduler", "tcp://127.0.0.1:1")


@pytest.mark.parametrize("address", ["not an address", "tcp://", "http://127.0.0.1:1"])
def test_a_malformed_scheduler_address_is_one_line(tmp_path, capsys, monkeypatch, address):
    import comparison.sweep as S
    monkeypatch.setattr(S, "SCHEDULER_TIMEOUT", 1.0)
    assert main(["sweep", "ci", "--scheduler", address, "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "--scheduler")


# --- the older bad inputs ------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["scenario", "vehicle", "sweep", "golden"])
@pytest.mark.parametrize("junk", [b"\xe9", b"\xff\xfe", b"\x80abc"])
def test_a_file_that_is_not_utf8_is_named(tmp_path, capsys, which, junk):
    if which == "scenario":
        f = tmp_path / "mine.toml"
        f.write_bytes((DATA / "scenarios" / "dallara_overtake_nominal.toml").read_bytes() + b'\nnote = "' + junk + b'"\n')
        argv, named = ["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")], f
    elif which == "vehicle":
        v = tmp_path / "car.toml"
        v.write_bytes((DATA / "vehicles" / "dallara_av21.toml").read_bytes() + b'\n# caf' + junk + b'\n')
        f = _scenario(tmp_path, "dallara_overtake_nominal", replace=[('vehicle = "dallara_av21"', 'vehicle = "car.toml"')])
        argv, named = ["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")], v.name
    elif which == "sweep":
        f = tmp_path / "s.toml"
        f.write_bytes((DATA / "sweeps" / "ci.toml").read_bytes() + b'\n# ' + junk + b'\n')
        argv, named = ["sweep", str(f), "--out", str(tmp_path / "o")], f
    else:
        gold = tmp_path / "golden"
        gold.mkdir()
        (gold / "ev_torque_vectoring.csv").write_bytes(b"metric,value\n" + junk + b",1\n")
        argv, named = ["regress", "ev_torque_vectoring", "--steps", "3", "--golden-dir", str(gold)], "ev_torque_vectoring.csv"
    assert main(argv) == 2
    one_line_error(capsys, named, "UTF-8")


@pytest.mark.parametrize("depth", [200, 2000])
@pytest.mark.parametrize("which", ["scenario", "vehicle"])
def test_a_deeply_nested_file_is_named(tmp_path, capsys, depth, which):
    nest = "x = " + "[" * depth + "]" * depth + "\n"
    if which == "scenario":
        f = tmp_path / "deep.toml"
        f.write_text(nest)
        named = f
    else:
        v = tmp_path / "deep_car.toml"
        v.write_text(nest)
        f = _scenario(tmp_path, "dallara_overtake_nominal", replace=[('vehicle = "dallara_av21"', 'vehicle = "deep_car.toml"')])
        named = v.name
    assert main(["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")]) == 2
    one_line_error(capsys, named)


@pytest.mark.parametrize("field", ["I_xx", "h_cg", "not_a_field"])
def test_vehicle_changes_that_are_not_one_parameter_are_refused(tmp_path, capsys, field):
    f = _scenario(tmp_path, "dallara_overtake_nominal", f"[vehicle_changes]\n{field} = 5000.0\n")
    assert main(["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")]) == 2
    one_line_error(capsys, f, f"vehicle_changes.{field}")


@pytest.mark.parametrize("old, new, field, reason", [
    ("Q = [100.0, 30.0", 'Q = [100.0, "x"', "controller.Q[1]", "must be a valid number"),
    ("R = [1000.0]", "R = [-1.0]", "controller.R[0]", "greater than 0"),
    ("R = [1000.0]", "R = [0.0]", "controller.R[0]", "greater than 0"),
    ("R = [1000.0]", 'R = ["dare"]', "controller.R[0]", "must be a valid number"),
])
def test_list_fields_name_the_item_and_the_reason(tmp_path, capsys, old, new, field, reason):
    f = _scenario(tmp_path, "dallara_overtake_nominal", replace=[(old, new)])
    assert main(["solve", str(f), "--step", "0"]) == 2
    err = one_line_error(capsys, f, field, reason)
    assert "literal" not in err


def test_front_slip_as_readme_gives_it_runs_with_a_rate_limit(tmp_path):
    """README: constraints = [..., "front_slip"] needs the steering-rate limit (the rate-aware form)."""
    from comparison.closed_loop import run_closed_loop
    f = _scenario(tmp_path, "bmw_curve_06g", replace=[("[controller]\n", '[controller]\nconstraints = ["rear_slip", '
                                                                          '"yaw_rate", "front_slip"]\n')])
    df = run_closed_loop(load_scenario(f), "realtime", steps=5)
    assert df.attrs["status"] == "completed" and (df.status == "optimal").all()


@pytest.mark.parametrize("engine", ["compiled", "python"])
@pytest.mark.parametrize("name", ["dallara_overtake_nominal", "ev_torque_vectoring"])
@pytest.mark.parametrize("u", [0.0, -3.0, math.nan])
def test_a_plant_step_at_a_speed_the_model_cannot_take_raises(engine, name, u):
    import vehicle as V
    sc = load_scenario(name)
    plant = V.Plant(sc.vehicle, V.make_tire(sc.vehicle, None), V.Environment(), engine=engine)
    x = np.asarray(plant.reset(start_condition(sc), V.Environment()), float).copy()
    x[V.plant_states(sc.vehicle).index("u")] = u
    with pytest.raises(ValueError, match="u = 0|u = -3|not finite"):
        plant.step(x, np.zeros(8), sc.dt, V.Environment())


def test_a_csv_path_that_is_a_folder_is_refused_before_the_run(tmp_path, capsys):
    out = tmp_path / "o"
    (out / "dallara_overtake_nominal" / "trajectory_realtime.csv").mkdir(parents=True)
    assert main(["run", "dallara_overtake_nominal", "--steps", "2", "--out-dir", str(out)]) == 2
    one_line_error(capsys, "trajectory_realtime.csv")
    assert not list((out / "dallara_overtake_nominal").glob("*.png"))


def test_regress_update_of_a_relative_scenario_path(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    _scenario(tmp_path / "mine", "dallara_overtake_nominal", name="by_path")
    args = ["regress", "mine/by_path.toml", "--steps", "6", "--golden-dir", "gold"]
    assert main([*args, "--update"]) == 0
    assert (tmp_path / "gold" / "by_path.csv").exists()
    assert main(args) == 0


@pytest.mark.parametrize("failures, started", [(0, True), (1, True), (2, True), (3, False)])
def test_a_cluster_whose_worker_is_lost_while_starting_is_started_again(capsys, failures, started):
    from comparison import sweep as S
    calls = []

    class Flaky:
        def __init__(self, **kw):
            calls.append(kw)
            if len(calls) <= failures:
                raise RuntimeError("Nanny failed to start.")

    if started:
        assert isinstance(S._start_cluster(Flaky, 2), Flaky)
        assert len(calls) == failures + 1 and all(c["n_workers"] == 2 for c in calls)
        assert capsys.readouterr().err.count("starting it again") == failures
    else:
        with pytest.raises(ValueError, match=f"did not start in {S.CLUSTER_STARTS} tries: Nanny failed to start"):
            S._start_cluster(Flaky, 2)


def test_a_sweep_contains_a_controller_that_hangs_in_python_or_in_c(tmp_path):
    """A spin (Python) is stopped at the limit; a sleep (blocked in C, where a worker thread cannot be
    interrupted) ends its worker after the grace: both are error rows, and every other run is done."""
    from comparison.sweep import read_results, run_sweep
    f = _sweep(tmp_path, f"""
        scenario = "dallara_overtake_nominal"
        controllers = ["realtime", "{MOD}:ctrl_spin", "{MOD}:ctrl_sleep", "{MOD}:ctrl_raise_at_5", "{MOD}:ctrl_sys_exit",
                       "{MOD}:ctrl_keyboard_interrupt"]
        steps = 8
        [grid]
        "run.speed" = [45.0]
    """)
    counts = run_sweep(load_sweep(f), tmp_path / "out", workers=1, call_timeout=1.0)
    rows = read_results(tmp_path / "out").set_index("controller")
    assert counts["ran"] == 6 and len(rows) == 6
    assert rows.loc["realtime", "status"] == "ok"
    for ctrl, words, step in ((f"{MOD}:ctrl_spin", "no answer within 1 s", 2), (f"{MOD}:ctrl_sleep", "no answer within 1 s", 2),
                              (f"{MOD}:ctrl_raise_at_5", "PluginBug: the solver blew up", 5),
                              (f"{MOD}:ctrl_sys_exit", "called sys.exit(3)", 2),
                              (f"{MOD}:ctrl_keyboard_interrupt", "KeyboardInterrupt raised by the plug-in", 2)):
        row = rows.loc[ctrl]
        assert row.status == "error" and words in row.error, (ctrl, row.error)
        assert row.error_at_step == step


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_cluster_starts_is_taken_once_it_is_up(sig):
    """Ctrl-C or SIGTERM during the LocalCluster's start waits for its end (interrupted halfway, the
    cluster's exit hook printed a traceback), then ends the sweep as Ctrl-C does."""
    import os
    import signal as S

    from comparison.sweep import _ctrl_c_deferred
    reached = False
    with pytest.raises(KeyboardInterrupt):
        with _ctrl_c_deferred():
            os.kill(os.getpid(), getattr(S, sig))
            reached = True               # the start goes on after the signal
    assert reached


def test_a_sweep_of_plug_ins_only_survives_one_that_ends_its_process(tmp_path):
    """No run of a user's plug-in runs in the sweep's own process: an os._exit there ended the sweep
    without a word. Each ends its worker (every try), and is a row saying so."""
    from comparison.sweep import read_results, run_sweep
    f = _sweep(tmp_path, f"""
        scenario = "dallara_overtake_nominal"
        controllers = ["{MOD}:ctrl_os_exit", "{MOD}:ctrl_raise_at_5"]
        steps = 8
        [grid]
        "run.speed" = [45.0, 50.0]
    """)
    counts = run_sweep(load_sweep(f), tmp_path / "out", workers=1)
    rows = read_results(tmp_path / "out")
    assert counts["ran"] == 4 and (rows.status == "error").all()
    killed = rows[rows.controller == f"{MOD}:ctrl_os_exit"]
    assert len(killed) == 2 and killed.error.str.contains("its worker process ended").all()


def test_a_sweep_keeping_trajectories_takes_a_run_that_ended_at_its_first_step(tmp_path):
    from comparison.sweep import read_results, run_sweep
    f = _sweep(tmp_path, f"""
        scenario = "dallara_overtake_nominal"
        controllers = ["realtime", "{MOD}:ctrl_raise_at_0"]
        steps = 6
    """)
    counts = run_sweep(load_sweep(f), tmp_path / "out", workers=1, trajectories=True)
    rows = read_results(tmp_path / "out").set_index("controller")
    assert counts["ran"] == 2 and rows.loc[f"{MOD}:ctrl_raise_at_0", "status"] == "error"
    assert len(list((tmp_path / "out" / "_trajectories").glob("*.parquet"))) == 2


def test_regress_update_writes_nothing_for_a_run_that_ended_in_an_error(tmp_path, capsys):
    args = ["regress", "dallara_overtake_nominal", "--steps", "6", "--controller", f"{MOD}:ctrl_raise_at_5",
            "--golden-dir", str(tmp_path)]
    assert main([*args, "--update"]) == 2
    one_line_error(capsys, "ended in an error", "at step 5", "no golden table written")
    assert not list(tmp_path.glob("*.csv"))
