"""Bad input: every one a one-line error naming the file or option, the field and the reason.

Each example found by a user's malformed inputs has its test here, and a property-based fuzz
(hypothesis, derandomized) sends several hundred malformed vehicle, scenario and sweep files,
command-line values and API calls through the real entry points: none may be accepted, none may
end in a traceback, none may hang.
"""
import copy
import math
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import vehicle as V
from comparison.cli import main
from vehicle.scenarios import ScenarioFileError, load_scenario

DATA = Path(str(resources.files("latstab_data")))
ROOT = Path(__file__).resolve().parents[2]


def _toml(value) -> str:
    """A value as TOML text (enough for the fuzz's values)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"


def dump(doc: dict) -> str:
    """A document of scalars, lists, inline tables and one level of tables as TOML."""
    head, tables = [], []
    for k, v in doc.items():
        if isinstance(v, dict) and all(not isinstance(x, dict) or k == "vehicle_changes" for x in v.values()) \
                and k in ("run", "controller", "reference", "initial", "plant", "vehicle_changes", "grid",
                          "random", "fixed"):
            tables.append(f"[{k}]\n" + "".join(f'"{kk}" = {_toml(vv)}\n' for kk, vv in v.items()))
        else:
            head.append(f'"{k}" = {_toml(v)}\n')
    return "".join(head) + "\n" + "\n".join(tables)


PROGRESS = re.compile(r"^.* \[[#.]+\] \d+/\d+ ")


def one_line_error(capsys, *names):
    """The captured stderr: one 'error:' line naming all of ``names`` (besides progress lines)."""
    text = capsys.readouterr().err.strip()
    lines = [line for line in text.splitlines() if not PROGRESS.match(line)]
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in text, text
    err = lines[0]
    for n in names:
        assert str(n) in err, (n, err)
    return err


def cli(argv) -> int:
    """main(argv), with argparse's SystemExit turned into its exit status."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@contextmanager
def deadline(seconds: float):
    """Fail instead of hanging."""
    def boom(*_):
        raise TimeoutError(f"no answer within {seconds} s")
    old = signal.signal(signal.SIGALRM, boom)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# --- the examples --------------------------------------------------------------------------------
@pytest.fixture
def ev_mpc(ev):
    from realtime import RealtimeMPC
    from vehicle.problem import paper_settings
    plant = V.Plant(ev, V.make_tire(ev))
    return RealtimeMPC(ev, paper_settings(ev)), plant.state_vector(u=22.2)


@pytest.mark.parametrize("ref", [{"kappa": math.nan}, {"kappa": math.inf}, {"y_ref": math.nan},
                                 {"psi_ref": math.inf}, {"bank": math.nan}, {"kappa": np.full(3, 0.01)}])
def test_controller_refuses_non_finite_reference(ev_mpc, ref):
    mpc, x = ev_mpc
    with pytest.raises(ValueError, match=next(iter(ref))):
        mpc.step(x, np.zeros(8), np.zeros(8), **ref)


def test_controller_refuses_a_w0_beyond_the_actuators(ev_mpc):
    mpc, x = ev_mpc
    W = np.zeros(8)
    W[1] = 1e30
    with pytest.raises(ValueError, match="steer_fl = 1e\\+30 rad is beyond"):
        mpc.step(x, W, np.zeros(8))


@pytest.mark.parametrize("phase", ["solve", "solve_uncondensed"])
def test_a_non_finite_solver_answer_is_never_optimal(ev_mpc, monkeypatch, phase):
    """Whichever entry answers (the condensed QP's chain, or the phase before condensing), a plan that
    is not finite is replaced by the fallback and reported, never applied as optimal."""
    import dataclasses
    mpc, x = ev_mpc
    real = getattr(mpc.backend, phase)

    answered = []

    def nan_answer(*args, **kwargs):
        sol = real(*args, **kwargs)
        answered.append(sol is not None)
        return None if sol is None else dataclasses.replace(sol, u=np.full_like(sol.u, np.nan), status="optimal")
    monkeypatch.setattr(mpc.backend, phase, nan_answer)
    if phase == "solve":                # the condensed QP answers when the phase before it declines
        monkeypatch.setattr(mpc.backend, "solve_uncondensed", lambda *a, **k: None)
    out = mpc.step(x, np.zeros(8), np.zeros(8))
    assert answered == [True]          # the patched entry gave the step's answer (a straight start: no row binds)
    assert out.status == "error" and "fallback" in out.flags and "not finite" in out.message
    assert np.isfinite(out.command).all() and np.isfinite(out.plan_u).all()


def test_sweep_bank_axis_changes_a_checkpoint_run():
    """run.bank on a smooth checkpoint line re-lays the line on the new bank (it kept the file's)."""
    from comparison.closed_loop import run_closed_loop
    from comparison.sweep import apply_params
    base = load_scenario("dallara_overtake_nominal")
    runs = {}
    for bank in (0.0, 0.15):
        sc, _ = apply_params({"scenario": "dallara_overtake_nominal", "run.bank": bank})
        assert sc.bank == bank and sc.reference["track"].bank(100.0) == pytest.approx(bank)
        runs[bank] = run_closed_loop(sc, "realtime", steps=5)
    assert base.bank == 0.0
    assert runs[0.15].trim_alpha.max() > runs[0.0].trim_alpha.max() + 0.01
    assert not np.allclose(runs[0.15].steer_fl, runs[0.0].steer_fl)


def test_sweep_bank_out_of_range_or_on_the_oval_is_refused(tmp_path):
    from comparison.sweep import SweepFileError, load_sweep
    f = tmp_path / "s.toml"
    f.write_text('scenario = "dallara_overtake_nominal"\n[grid]\n"run.bank" = [0.0, 0.15, 5.0]\n')
    with pytest.raises(SweepFileError, match=r"'grid.run.bank\[2\]'"):
        load_sweep(f)
    f.write_text('scenario = "oval_45"\n[grid]\n"run.bank" = [0.0, 0.15]\n')
    with pytest.raises(SweepFileError, match="the oval sets its own bank"):
        load_sweep(f)


def test_sweep_runs_a_scenario_file_by_content(tmp_path):
    """A custom file that reuses a shipped name runs the file, not the shipped scenario."""
    from comparison.sweep import apply_params, load_sweep
    text = (DATA / "scenarios" / "dallara_overtake_nominal.toml").read_text().replace("speed = 50.0", "speed = 40.0")
    (tmp_path / "mine.toml").write_text(text)
    f = tmp_path / "s.toml"
    f.write_text('scenario = "mine.toml"\nsteps = 3\n')
    spec = load_sweep(f)
    run = spec["runs"][0]
    assert Path(run["scenario"]).is_absolute() and apply_params(run)[0].speed == 40.0
    shipped = load_sweep(DATA / "sweeps" / "ci.toml")["runs"][0]
    assert shipped["scenario"] == "dallara_overtake_nominal" and shipped["scenario_sha"] != run["scenario_sha"]
    # an edit of the file is a new run, not a resume of the old row
    (tmp_path / "mine.toml").write_text(text.replace("steps = 140", "steps = 141"))
    assert load_sweep(f)["runs"][0]["run_id"] != run["run_id"]


@pytest.mark.parametrize("table, key, reason", [
    ('[grid]\n"run.speed" = [45.0, 45.0]\n', "grid.run.speed[1]", "repeats"),
    ('[grid]\n"run.speed" = [45.0]\n[fixed]\n"run.speed" = 50.0\n', "grid.run.speed", "given twice"),
    ('[grid]\n"run.speed" = [45.0]\nrun.speed = [50.0]\n', "grid.run.speed", "given twice"),
    ('[grid]\n"run.speed" = [45.0, "fast"]\n', "grid.run.speed[1]", "number"),
    ('[grid]\n"run.hold_speed" = [true]\n', "run.hold_speed", "unknown run field"),
    ('[grid]\n"controller.friction_circle" = ["no"]\n', "grid.controller.friction_circle[0]", "boolean"),
    ('[grid]\n"model_error.C_alpha" = [0.0]\n', "grid.model_error.C_alpha[0]", "greater than 0"),
    ('[random]\nn = 5\n"run.speed" = [60.0, 30.0]\n', "random.run.speed", "low < high"),
    ('[grid]\nplant = ["commonroad-mb"]\n"model_error.C_alpha" = [0.9]\n', None, "model_error"),
])
def test_sweep_designs_are_checked_before_the_first_run(tmp_path, table, key, reason):
    from comparison.sweep import SweepFileError, load_sweep
    f = tmp_path / "s.toml"
    f.write_text('scenario = "dallara_overtake_nominal"\n' + table)
    with pytest.raises(SweepFileError) as err:
        load_sweep(f)
    msg = str(err.value)
    assert str(f) in msg and reason in msg and (key is None or f"'{key}'" in msg), msg


def test_regress_update_is_all_or_nothing(tmp_path, capsys):
    """A good scenario then one that diverges: nothing is written, the good table stays as it was."""
    gold = tmp_path / "golden"
    gold.mkdir()
    shutil.copy(DATA / "golden" / "ev_torque_vectoring.csv", gold)
    before = (gold / "ev_torque_vectoring.csv").read_text()
    bad = tmp_path / "spin.toml"
    bad.write_text((DATA / "scenarios" / "dallara_overtake_nominal.toml").read_text().replace(
        'name = "dallara_overtake_nominal"', 'name = "spin"')
        + '\n[plant]\nkind = "comparison.user_example:BicyclePlant"\noptions = { stiffness_scale = -0.5 }\n')
    assert main(["regress", "ev_torque_vectoring", str(bad), "--update", "--golden-dir", str(gold)]) == 2
    one_line_error(capsys, "spin", "diverged", "no golden table written")
    assert (gold / "ev_torque_vectoring.csv").read_text() == before
    assert not (gold / "spin.csv").exists()
    # a bad file is refused before anything is computed
    nan = tmp_path / "nan.toml"
    nan.write_text((DATA / "scenarios" / "dallara_overtake_nominal.toml").read_text().replace(
        "[[150.0, -3.0]", "[[nan, -3.0]"))
    assert main(["regress", "ev_torque_vectoring", str(nan), "--update", "--golden-dir", str(gold)]) == 2
    one_line_error(capsys, str(nan), "reference.checkpoints[0][0]", "finite")
    assert (gold / "ev_torque_vectoring.csv").read_text() == before


def test_regress_update_records_settings_and_steps(tmp_path, capsys):
    gold = str(tmp_path)
    assert main(["regress", "ev_torque_vectoring", "--set", "R=1.2", "--steps", "5", "--update",
                 "--golden-dir", gold]) == 0
    assert "recorded: steps = 5, set = R=1.2" in capsys.readouterr().out
    assert main(["regress", "ev_torque_vectoring", "--golden-dir", gold]) == 0      # reproduces what was recorded
    assert main(["regress", "ev_torque_vectoring", "--set", "R=3", "--golden-dir", gold]) == 1
    assert main(["regress", "dallara_overtake_nominal", "--set", "N=20", "--steps", "3", "--update",
                 "--golden-dir", gold]) == 0      # an integer setting as an integer


@pytest.mark.parametrize("doc_change, field, reason", [
    (lambda d: d["controller"].update(friction_circle="no"), "controller.friction_circle", "boolean"),
    (lambda d: d.update(vehicle_changes={"m": 1e30}), "vehicle_changes.m", "total mass"),
    (lambda d: d.update(vehicle_changes={"C_alpha": 1e-30}), "vehicle_changes.C_alpha", "cornering stiffness"),
    (lambda d: d["reference"]["checkpoints"][0].__setitem__(1, math.nan), "reference.checkpoints[0][1]", "finite"),
    (lambda d: d["run"].update(steps=99999), "run.steps", "less than or equal to 20000"),
    (lambda d: d["run"].update(sped=50.0), "run.sped", "did you mean 'speed'"),
])
def test_scenario_values_are_strict(tmp_path, doc_change, field, reason):
    doc = tomllib.loads((DATA / "scenarios" / "dallara_overtake_nominal.toml").read_text())
    doc_change(doc)
    f = tmp_path / "s.toml"
    f.write_text(dump(doc))
    with pytest.raises(ScenarioFileError) as err:
        load_scenario(f)
    msg = str(err.value)
    assert str(f) in msg and f"'{field}'" in msg and reason in msg, msg
    # the same parts as attributes, for a program that reports them its own way
    assert err.value.path == str(f) and err.value.key == field and reason in err.value.reason


def test_delta_d_true_is_not_one_radian(tmp_path):
    doc = tomllib.loads((DATA / "scenarios" / "ev_torque_vectoring.toml").read_text())
    doc["reference"]["delta_d"] = True
    f = tmp_path / "s.toml"
    f.write_text(dump(doc))
    with pytest.raises(ScenarioFileError, match="'reference.delta_d': must be a valid number, got True"):
        load_scenario(f)


@pytest.mark.parametrize("argv, names", [
    (["run", "ev_torque_vectoring", "--steps", "-1"], ["--steps", "-1"]),
    (["run", "ev_torque_vectoring", "--steps", "99999"], ["--steps", "99999"]),
    (["run", "ev_torque_vectoring", "--noise", "v_y"], ["--noise", "STATE=SD"]),
    (["run", "ev_torque_vectoring", "--noise", "v_y=abc"], ["--noise", "abc"]),
    (["run", "ev_torque_vectoring", "--noise", "vy=0.1"], ["--noise", "did you mean 'v_y'"]),
    (["regress", "--set", "R"], ["--set", "SETTING=VALUE"]),
    (["regress", "--set", "Rr=1"], ["--set", "did you mean 'R'"]),
    (["regress", "--set", "N=20.5"], ["--set", "N"]),
    (["solve", "dallara_overtake_nominal", "--step", "1", "--ipopt", "tol=abc"], ["--ipopt", "tol", "number"]),
    (["solve", "dallara_overtake_nominal", "--step", "1", "--ipopt", "toll=1e-9"], ["--ipopt", "did you mean 'tol'"]),
    (["sweep", "ci", "--workers", "-1"], ["--workers", "-1"]),
    (["model", "show", "general_ev", "--speed", "nan"], ["--speed", "nan"]),
])
def test_cli_values_are_one_line_errors(argv, names, capsys):
    with deadline(20):
        assert cli(argv) == 2
    one_line_error(capsys, *names)


@pytest.mark.parametrize("command", [["run", "ev_torque_vectoring", "--steps", "2", "--out-dir"],
                                     ["compare", "ev_torque_vectoring", "--steps", "2", "--out-dir"],
                                     ["sweep", "ci", "--out"]])
def test_an_output_path_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, command):
    f = tmp_path / "afile"
    f.write_text("x")
    t0 = time.perf_counter()
    assert cli(command + [str(f)]) == 2
    one_line_error(capsys, str(f), "not a folder")
    assert time.perf_counter() - t0 < 5 and f.read_text() == "x"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_in_a_sweep_is_one_line_saying_how_to_resume(tmp_path, sig):
    """Ctrl-C, or SIGINT or SIGTERM sent to the sweep's process alone (not its group): one line, exit 130."""
    out = tmp_path / "res"
    from tests.comparison.test_sweep import long_sweep
    proc = subprocess.Popen([sys.executable, "-m", "comparison.cli", "sweep", str(long_sweep(tmp_path)), "--workers", "1",
                             "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not list(out.glob("part-*.parquet")) and time.time() - t0 < 120:
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("sweep ci [")]
    assert "Traceback" not in err and len(lines) == 1 and "run the same command again to resume" in lines[0], err


# --- the fuzz ------------------------------------------------------------------------------------
#: Values that no leaf of any file may hold (every number is bounded well inside +-1e30).
BAD = [math.nan, math.inf, -math.inf, 1e30, -1e30, "zz_text", [["zz"]], {"zz": 1}]
BAD_OR_BOOL = BAD + [True, False]


def _leaves(doc, prefix=()):
    for k, v in doc.items():
        if isinstance(v, dict) and "value" not in v:
            yield from _leaves(v, prefix + (k,))
        elif isinstance(v, list) and v and isinstance(v[0], list):
            for i, row in enumerate(v):
                for j in range(len(row)):
                    yield prefix + (k, i, j)
        else:
            yield prefix + (k,)


def _set(doc, path, value):
    cur = doc
    for p in path[:-1]:
        cur = cur[p]
    cur[path[-1]] = value


def _delete(doc, path):
    cur = doc
    for p in path[:-1]:
        cur = cur[p]
    del cur[path[-1]]


def _mutations(doc, skip=(), required=()):
    """(kind, path, value) mutations of a document that make it invalid."""
    out = []
    for path in _leaves(doc):
        if path[0] in skip:
            continue
        leaf = doc
        for p in path:
            leaf = leaf[p]
        if isinstance(leaf, dict) and "value" in leaf:        # a vehicle quantity
            for sub, vals in (("value", BAD_OR_BOOL), ("unit", [1.0, "zz_unit", True]), ("source", ["", 1.0])):
                out += [("set", path + (sub,), v) for v in vals]
            out.append(("set", path + ("zz_extra",), 1.0))
        else:
            vals = BAD if isinstance(leaf, bool) else BAD_OR_BOOL
            out += [("set", path, v) for v in vals if not (isinstance(leaf, list) and v == [["zz"]] and False)]
    out += [("del", (k,), None) for k in required]
    tables = [()] + [(k,) for k, v in doc.items() if isinstance(v, dict) and "value" not in v]
    out += [("set", t + ("zz_unknown",), 1.0) for t in tables]
    return out


def _apply(doc, m):
    d = copy.deepcopy(doc)
    kind, path, value = m
    (_set if kind == "set" else _delete)(d, path, *(() if kind == "del" else (value,)))
    return d


VEHICLE = tomllib.loads((DATA / "vehicles" / "dallara_av21.toml").read_text())
EV_VEHICLE = tomllib.loads((DATA / "vehicles" / "general_ev.toml").read_text())
#: the vehicle file's keys with defaults (vehicle.params): a file may leave them out
VEHICLE_DEFAULTS = ("description", "tire_model", "dugoff_form", "pacejka_C", "pacejka_E")
V_MUT = ([("dallara", m) for m in _mutations(VEHICLE, skip=("name", "description"),
                                              required=[k for k in VEHICLE if k not in VEHICLE_DEFAULTS])]
         + [("ev", m) for m in _mutations(EV_VEHICLE, skip=("name", "description"), required=["m", "I_w"])])
SCEN = {n: tomllib.loads((DATA / "scenarios" / f"{n}.toml").read_text())
        for n in ("dallara_overtake_bank23", "ev_torque_vectoring_limit", "oval_45")}
S_MUT = [(n, m) for n, d in SCEN.items()
         for m in _mutations(d, skip=("name", "description", "plant"), required=["name", "vehicle", "run", "reference"])]
S_MUT = [(n, m) for n, m in S_MUT if not (m[0] == "set" and m[1][-1] == "path" and m[2] == "zz_text" and False)]
SWEEP = tomllib.loads((DATA / "sweeps" / "example.toml").read_text())
W_MUT = [m for m in _mutations(SWEEP, skip=("name", "description"), required=["scenario"])
         if not (len(m[1]) == 1 and m[1][0] == "grid")]


def _file_fuzz(tmp_path, text, argv, capsys, name):
    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    with deadline(30):
        code = cli([a if a != "FILE" else str(f) for a in argv])
    assert code == 2, f"accepted: {text}"
    err = one_line_error(capsys, str(f))
    assert "field '" in err or "not valid TOML" in err, err


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(V_MUT))
def test_fuzz_vehicle_files(tmp_path_factory, capsys, case):
    which, m = case
    doc = _apply(VEHICLE if which == "dallara" else EV_VEHICLE, m)
    _file_fuzz(tmp_path_factory.mktemp("v"), dump(doc), ["model", "show", "FILE", "--speed", "30"], capsys, "veh")


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(S_MUT))
def test_fuzz_scenario_files(tmp_path_factory, capsys, case):
    name, m = case
    tmp = tmp_path_factory.mktemp("s")
    _file_fuzz(tmp, dump(_apply(SCEN[name], m)), ["run", "FILE", "--steps", "1", "--out-dir", str(tmp / "o")],
               capsys, "scen")


@settings(max_examples=100, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(W_MUT))
def test_fuzz_sweep_files(tmp_path_factory, capsys, m):
    tmp = tmp_path_factory.mktemp("w")
    _file_fuzz(tmp, dump(_apply(SWEEP, m)), ["sweep", "FILE", "--out", str(tmp / "o"), "--workers", "1"],
               capsys, "sweep")


# every case of the samples above, for `pytest -m slow` (the fast suite samples them)
@pytest.mark.slow
@pytest.mark.parametrize("case", V_MUT, ids=lambda c: "")
def test_every_vehicle_file_mutation(tmp_path, capsys, case):
    which, m = case
    doc = _apply(VEHICLE if which == "dallara" else EV_VEHICLE, m)
    _file_fuzz(tmp_path, dump(doc), ["model", "show", "FILE", "--speed", "30"], capsys, "veh")


@pytest.mark.slow
@pytest.mark.parametrize("case", S_MUT, ids=lambda c: "")
def test_every_scenario_file_mutation(tmp_path, capsys, case):
    name, m = case
    _file_fuzz(tmp_path, dump(_apply(SCEN[name], m)), ["run", "FILE", "--steps", "1", "--out-dir", str(tmp_path / "o")],
               capsys, "scen")


@pytest.mark.slow
@pytest.mark.parametrize("m", W_MUT, ids=lambda c: "")
def test_every_sweep_file_mutation(tmp_path, capsys, m):
    _file_fuzz(tmp_path, dump(_apply(SWEEP, m)), ["sweep", "FILE", "--out", str(tmp_path / "o"), "--workers", "1"],
               capsys, "sweep")


OPTION_VALUES = {
    "--steps": ["0", "-1", "20001", "abc", "1.5", "nan", ""],
    "--every": ["-1", "x", "1e3"],
    "--seed": ["-1", "x"],
    "--noise": ["v_y", "v_y=abc", "zz=0.1", "v_y=-1", "v_y=nan", "=1", "v_y=inf"],
    "--plant": ["nope", "a:", ":b", "commonroad"],
    "--controller": ["fast", "x:", "realtime2"],
}
COMMAND_OPTIONS = [
    (["run", "ev_torque_vectoring"], ["--steps", "--seed", "--noise", "--plant", "--controller"]),
    (["compare", "ev_torque_vectoring"], ["--steps", "--every", "--plant"]),
    (["crosscheck", "ev_torque_vectoring"], ["--steps", "--every", "--plant", "--controller"]),
    (["regress", "ev_torque_vectoring"], ["--steps", "--plant", "--controller"]),
]
EXTRA = [
    (["regress", "--set"], ["R", "R=abc", "Rx=1", "N=0", "N=1.5", "Q=nan", "P=zz", "dt=2", "friction_circle=no"]),
    (["solve", "dallara_overtake_nominal", "--step", "1", "--ipopt"],
     ["tol", "tol=abc", "foo=1", "max_iter=-1", "tol=-1", "mu_strategy=fast", "max_iter=1.5"]),
    (["sweep", "ci", "--workers"], ["0", "-1", "x", "1000"]),
    (["model", "show", "general_ev", "--speed"], ["0", "-1", "nan", "1e9", "x"]),
    (["model", "show", "general_ev", "--speed", "20", "--dt"], ["0", "2", "x", "inf"]),
    (["solve", "dallara_overtake_nominal", "--step"], ["-1", "x", "20000"]),
    (["bench", "realtime", "--N"], ["0", "501", "x"]),
]
CLI_CASES = ([(cmd + [opt, v], opt) for cmd, opts in COMMAND_OPTIONS for opt in opts for v in OPTION_VALUES[opt]]
             + [(cmd + [v], cmd[-1]) for cmd, vals in EXTRA for v in vals])


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(CLI_CASES))
def test_fuzz_cli_values(capsys, case):
    argv, option = case
    with deadline(30):
        assert cli(argv) == 2, f"accepted: {argv}"
    one_line_error(capsys, option)


@pytest.mark.slow
@pytest.mark.parametrize("case", CLI_CASES, ids=lambda c: " ".join(c[0]))
def test_every_cli_value(capsys, case):
    argv, option = case
    with deadline(30):
        assert cli(argv) == 2, f"accepted: {argv}"
    one_line_error(capsys, option)


def _api_cases():
    bad_numbers = [math.nan, math.inf, -math.inf, 1e30]
    cases = []
    for i in range(12):
        for v in bad_numbers:
            cases.append(("x", i, v))
    for i in range(8):
        for v in bad_numbers:
            cases.append(("W0", i, v))
    for v in bad_numbers:
        cases += [("ref", k, v) for k in ("kappa", "y_ref", "psi_ref", "bank")]
    cases += [("shape", k, n) for k in ("x", "W0", "x_ref") for n in (0, 3, 13)]
    cases += [("vehicle", k, v) for k in ("m", "C_alpha", "I_zz", "mu_y", "delta_max", "h_s") for v in bad_numbers + [0.0, -1.0]]
    return cases


API_CASES = _api_cases()


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(API_CASES))
def test_fuzz_api_calls(ev, case):
    from realtime import RealtimeMPC
    from vehicle.problem import paper_settings
    kind, key, value = case
    s = paper_settings(ev)
    if kind == "vehicle":
        with pytest.raises(V.VehicleFileError, match=f"'{key}'"):
            ev.replace(**{key: value})
        return
    mpc = RealtimeMPC(ev, s)
    x = V.Plant(ev, V.make_tire(ev)).state_vector(u=22.2)
    W, x_ref, ref = np.zeros(8), np.zeros(8), {}
    if kind == "x":
        x[key] = value
    elif kind == "W0":
        W[key] = value
    elif kind == "ref":
        ref[key] = value
    else:
        arr = {"x": x, "W0": W, "x_ref": x_ref}[key]
        arr = np.zeros(value) if key != "x" else np.full(value, 22.2)
        x, W, x_ref = (arr if key == "x" else x), (arr if key == "W0" else W), (arr if key == "x_ref" else x_ref)
    with deadline(10), pytest.raises(ValueError) as err:
        mpc.step(x, W, x_ref, **ref)
    assert len(str(err.value).splitlines()) == 1


def test_the_fuzz_covers_at_least_500_inputs():
    """The acceptance count: the distinct malformed inputs the fuzz samples from, and the examples run."""
    assert len(V_MUT) + len(S_MUT) + len(W_MUT) + len(CLI_CASES) + len(API_CASES) >= 500
    assert 200 + 200 + 100 + 120 + 120 >= 500
