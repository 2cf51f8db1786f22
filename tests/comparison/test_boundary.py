"""The boundary around a user's code (comparison.boundary): every way a plant or controller in
tests/comparison/misbehaving.py goes wrong ends the run with status error, the step, the plug-in,
the member and the plug-in's own words in one line, the rows before it kept; a call past the time
limit is stopped; nothing reaches the terminal as a traceback.  The expected step, row count and
words come from the fixture's definition of each fault, not from latstab's output."""
from __future__ import annotations

import math
import re
import time

import numpy as np
import pandas as pd
import pytest

from comparison import boundary as B
from comparison.cli import main
from comparison.closed_loop import run_closed_loop
from comparison.controllers import ControlStep
from vehicle.scenarios import load_scenario

from . import misbehaving as M

MOD = "tests.comparison.misbehaving"
SCENARIOS = ("dallara_overtake_nominal", "ev_torque_vectoring")
TIMEOUT = 0.25
STEPS = 6


@pytest.fixture(scope="module")
def scenarios():
    return {name: load_scenario(name) for name in SCENARIOS}


# --- the checks of each member's return, called directly ------------------------------------------

GOOD_STATES = [np.zeros(5), [0.0, 1.0, 2.0], (1, 2, 3), np.arange(12.0), np.float32([1, 2])]
BAD_STATES = [(None, "1-D array"), ("abc", "1-D array"), ({"x": 1}, "1-D array"), (np.zeros((2, 3)), "shape (2, 3)"),
              (np.zeros(0), "shape (0,)"), (3.0, "shape ()"), ([[1.0], [2.0]], "shape (2, 1)"),
              ([object(), object()], "1-D array"), (b"\x00\x01", "1-D array")]


@pytest.mark.parametrize("value", GOOD_STATES, ids=range(len(GOOD_STATES)))
def test_plant_state_accepts_a_vector(value):
    assert B.plant_state(value) is value
    assert B.start_state(value) is value


@pytest.mark.parametrize("value, words", BAD_STATES, ids=range(len(BAD_STATES)))
def test_plant_state_refuses(value, words):
    for check in (B.plant_state, B.start_state):
        with pytest.raises((TypeError, ValueError), match=re.escape(words)):
            check(value)


@pytest.mark.parametrize("i", range(6))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_start_state_must_be_finite_but_a_later_state_need_not(i, bad):
    x = np.arange(6.0)
    x[i] = bad
    assert B.plant_state(x) is x            # the loop's divergence check names it later
    with pytest.raises(ValueError, match=rf"not finite at positions \[{i}\]"):
        B.start_state(x)


NAMES = ("x", "y", "psi", "u", "v_y", "r", "phi", "phi_dot")


def _m(**changes):
    base = {n: float(i) for i, n in enumerate(NAMES)}
    base.update(changes)
    return {k: v for k, v in base.items() if v is not _DROP}


_DROP = object()
GOOD_MEASURES = [_m(), _m(extra="a note"), _m(u=np.float64(3.0)), _m(u=np.int64(3)), _m(phi=np.array(0.5)),
                 _m(phi=math.nan), _m(actuation=np.zeros(8)), _m(actuation=None), _m(actuation=list(range(8)))]
BAD_MEASURES = [(None, "expected a dict"), ([1, 2], "expected a dict"), ("x", "expected a dict"),
                (_m(phi=_DROP), "no phi"), (_m(x=_DROP, y=_DROP), "no x, y"), ({}, "reported nothing"),
                (_m(phi="0"), "phi is str"), (_m(phi=None), "phi is None"), (_m(phi=[1.0]), "phi is a list"),
                (_m(u=True), "u is bool"), (_m(r=1j), "r is complex"), (_m(psi=np.zeros(2)), "psi is an ndarray"),
                (_m(actuation=np.zeros(7)), "actuation must be 8"), (_m(actuation=np.full(8, np.inf)), "actuation must be 8"),
                (_m(actuation=np.zeros((2, 4))), "actuation must be 8")]


@pytest.mark.parametrize("value", GOOD_MEASURES, ids=range(len(GOOD_MEASURES)))
def test_measured_accepts(value):
    out = B.measured(NAMES)(value)
    assert all(isinstance(out[n], float) for n in NAMES)
    if value.get("actuation") is not None:
        assert out["actuation"].shape == (8,)


@pytest.mark.parametrize("value, words", BAD_MEASURES, ids=range(len(BAD_MEASURES)))
def test_measured_refuses(value, words):
    with pytest.raises((TypeError, ValueError), match=words):
        B.measured(NAMES)(value)


GOOD_REPORTS = [{}, {"RI": 0.1}, {"RI": np.nan}, {"alpha_fl": np.float32(0.1), "F_z_fl": 3}, {"RI": "0.5"}]
BAD_REPORTS = [(None, "expected a dict"), ([0.1], "expected a dict"), ({"RI": "high"}, "RI is str"),
               ({"alpha_fl": [1, 2]}, "alpha_fl is a list"), ({"F_y_rr": None}, "F_y_rr is None"),
               ({"RI": {"a": 1}}, "RI is a dict")]


@pytest.mark.parametrize("value", GOOD_REPORTS, ids=range(len(GOOD_REPORTS)))
def test_report_accepts(value):
    assert B.report(value) is value


@pytest.mark.parametrize("value, words", BAD_REPORTS, ids=range(len(BAD_REPORTS)))
def test_report_refuses(value, words):
    with pytest.raises((TypeError, ValueError), match=words):
        B.report(value)


#: faults that raise or hang rather than return something wrong
RAISING = ("sleep", "spin", "raise", "index_error", "evil_str", "base_exception", "generator_exit", "sys_exit",
           "sys_exit_0", "memory_error", "own_alarm_handler", "timer_cancelled", "os_exit", "command_raises")


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("fault", sorted(k for k in M.CONTROLLER_FAULTS if k not in RAISING))
def test_control_step_refuses_each_wrong_return(scenarios, name, fault):
    make, words = M.CONTROLLER_FAULTS[fault]
    if fault == "huge_torque" and name == "dallara_overtake_nominal":
        words = "torque_rl = 1e+09 N m is beyond"          # the Dallara has no torque: [-1e-6, 1e-6]
    with pytest.raises((TypeError, ValueError), match=re.escape(words.removeprefix("returned "))):
        B.control_step(scenarios[name].vehicle)(make(np.zeros(8)))   # ("returned" is the call's word)


@pytest.mark.parametrize("name", SCENARIOS)
def test_control_step_converts_an_object_with_the_fields(scenarios, name):
    out = B.control_step(scenarios[name].vehicle)(M._Attrs(command=[0.0] * 8, status="optimal", iterations=np.int64(3),
                                                           flags=["a"], solve_time=np.float32(1e-3)))
    assert isinstance(out, ControlStep) and out.iterations == 3 and out.flags == ("a",)
    assert out.command.dtype == float and out.command.shape == (8,)


def test_control_step_limits_are_the_vehicles(scenarios):
    """The limits come from the vehicle file: a steer just inside passes, just outside is refused."""
    p = scenarios["ev_torque_vectoring"].vehicle
    check = B.control_step(p)
    cmd = np.zeros(8)
    cmd[1] = p.delta_max * (1 - 1e-9)
    check(ControlStep(command=cmd.copy()))
    cmd[1] = p.delta_max * (1 + 1e-5)          # the check allows 1e-6 of rounding
    with pytest.raises(ValueError, match="steer_fl"):
        check(ControlStep(command=cmd))


# --- the boundary's call: exceptions, time limits, returns ---------------------------------------

def test_call_names_the_plug_in_member_and_step():
    guard = B.Boundary(1.0)
    guard.step = 7
    with pytest.raises(B.CallFailed) as info:
        guard.call("plant 'a:b'", "step", lambda: 1 / 0)
    e = info.value
    assert str(e) == "error at step 7 in plant 'a:b'.step: ZeroDivisionError: division by zero"
    assert "ZeroDivisionError" in e.traceback_text and isinstance(e.original, ZeroDivisionError)


@pytest.mark.parametrize("hang", [M._sleep, M._spin, lambda: [None for _ in iter(int, 1)]])
def test_a_call_past_its_limit_is_stopped(hang):
    t0 = time.monotonic()
    with B.Boundary(TIMEOUT) as guard, pytest.raises(B.CallFailed, match="timed out .* no answer within 0.25 s"):
        guard.call("controller 'x'", "step", hang)
    assert time.monotonic() - t0 < 5 * TIMEOUT + 1


def test_a_plug_ins_except_exception_does_not_swallow_the_time_limit():
    def stubborn():
        while True:
            try:
                time.sleep(60)
            except Exception:           # noqa: BLE001 - what a careless plug-in does
                pass
    with B.Boundary(TIMEOUT) as guard, pytest.raises(B.CallFailed, match="timed out"):
        guard.call("plant 'x'", "step", stubborn)


def test_a_call_in_another_thread_is_stopped_by_the_watchdog():
    import threading
    out = {}

    def worker():
        with B.Boundary(TIMEOUT) as guard:
            try:
                guard.call("plant 'x'", "step", M._spin)
            except B.CallFailed as exc:
                out["e"] = exc
    t = threading.Thread(target=worker)
    t.start()
    t.join(10)
    assert not t.is_alive() and out["e"].timed_out


@pytest.mark.parametrize("name", ["who", "member", "fn", "check", "self"])
def test_keyword_arguments_named_like_calls_own_pass_through(name):
    assert B.Boundary(1.0).call("c", "m", lambda **kw: kw, **({name: 1} if name != "check" else {})) == \
        ({name: 1} if name != "check" else {})


def test_the_alarm_is_left_as_it_was():
    import signal
    before = signal.getsignal(signal.SIGALRM)
    with B.Boundary(1.0) as guard:
        guard.call("c", "m", lambda: None)
    assert signal.getsignal(signal.SIGALRM) == before and signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


@pytest.mark.parametrize("value", [0, -1, math.nan, math.inf, "soon", None, 1e10, 1e300])
def test_call_timeout_must_be_a_positive_number(value):
    if value is None:
        assert B.check_timeout(None) == B.DEFAULT_TIMEOUT
        return
    with pytest.raises(ValueError, match="--call-timeout"):
        B.check_timeout(value)


# --- whole runs with a faulty plant ---------------------------------------------------------------

PLANT_CASES = [(member, fault, at) for member, faults in M.PLANT_FAULTS.items() for fault in faults
               for at in ((0,) if member == "reset" else (0, 2))]


def _expected_rows(member, at):
    """Rows a run keeps when ``member`` fails at step ``at``: the row of a step is written after
    the controller's step and the plant's report, before the plant's step."""
    return {"reset": 0, "measure": at, "report": at, "step": at + 1}[member]


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("member, fault, at", PLANT_CASES, ids=[f"{m}-{f}-{a}" for m, f, a in PLANT_CASES])
def test_a_faulty_plant_ends_the_run_as_an_error(scenarios, name, member, fault, at):
    plant = {"kind": f"{MOD}:Faulty", "options": {"member": member, "fault": fault, "at": at}}
    df = run_closed_loop(scenarios[name], M.NoProblem(None), steps=STEPS, plant=plant, call_timeout=TIMEOUT)
    a = df.attrs
    assert a["status"] == "error"
    assert a["error_at_step"] == at and len(df) == _expected_rows(member, at)
    assert f"at step {at} in plant '{MOD}:Faulty'.{member}: " in a["error_reason"]
    assert M.PLANT_FAULTS[member][fault][1] in a["error_reason"]
    assert "\n" not in a["error_reason"]
    if fault in ("raise", "value_error", "key_error", "zero_division"):
        assert "misbehaving.py" in a["error_traceback"]           # the plug-in's own frame, for the log
    if len(df):
        assert np.isfinite(df[["x", "y", "u"]].to_numpy()).all()


PLANT_HANGS = [(m, f) for m, fs in M.PLANT_FAULTS.items() for f in fs if f in ("sleep", "spin")]


def test_a_nan_state_later_is_divergence_not_an_error(scenarios):
    df = run_closed_loop(scenarios["dallara_overtake_nominal"], M.NoProblem(None), steps=STEPS,
                         plant={"kind": f"{MOD}:NoisyDivergence", "options": {"at": 3}})
    assert df.attrs["status"] == "diverged" and df.attrs["diverged_at_step"] == 3 and len(df) == 3
    assert "phi" in df.attrs["diverged_reason"]


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("factory, words", [("plant_factory_raises", "PluginBug: cannot build the plant"),
                                            ("plant_factory_none", "returned None, not a plant"),
                                            ("HalfPlant", "lacks step, measure, report"),
                                            ("nothing_here", "has no attribute 'nothing_here'")])
def test_a_plant_that_cannot_be_built_is_refused_before_the_run(scenarios, name, factory, words):
    with pytest.raises(ValueError, match=words) as info:
        run_closed_loop(scenarios[name], M.NoProblem(None), steps=STEPS, plant=f"{MOD}:{factory}")
    assert "\n" not in str(info.value) and f"{MOD}:{factory}" in str(info.value)


# --- whole runs with a faulty controller ----------------------------------------------------------

CTRL_CASES = [(fault, at) for fault in M.CONTROLLER_FAULTS if fault != "os_exit" for at in (0, 3)]


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("fault, at", CTRL_CASES, ids=[f"{f}-{a}" for f, a in CTRL_CASES])
def test_a_faulty_controller_ends_the_run_as_an_error(scenarios, name, fault, at):
    df = run_closed_loop(scenarios[name], M.controller(fault, at)(None), steps=STEPS, call_timeout=TIMEOUT)
    a = df.attrs
    words = M.CONTROLLER_FAULTS[fault][1]
    assert a["status"] == "error" and a["error_at_step"] == at and len(df) == at
    assert f"at step {at} in controller 'misbehaving'.step: " in a["error_reason"] and words in a["error_reason"]
    if len(df):           # the kept rows are the good steps: zero command, finite states
        assert (df.steer_fl == 0).all() and np.isfinite(df[["x", "y", "v_y", "r"]].to_numpy()).all()


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("factory, words", [("ctrl_factory_raises", "PluginBug: cannot build the controller"),
                                            ("ctrl_factory_none", "None"),
                                            ("NoKeywords", "keyword"),
                                            ("missing_attr", "has no attribute 'missing_attr'")])
def test_a_controller_that_cannot_run_is_refused_before_the_run(scenarios, name, factory, words):
    with pytest.raises(ValueError, match=words) as info:
        run_closed_loop(scenarios[name], f"{MOD}:{factory}", steps=STEPS)
    assert "\n" not in str(info.value)


# --- through the command line: one line, partial tables, the log, exit 1 --------------------------

@pytest.mark.parametrize("attr, step, words", [("ctrl_raise_at_0", 0, "PluginBug: the solver blew up"),
                                               ("ctrl_raise_at_5", 5, "PluginBug: the solver blew up"),
                                               ("ctrl_scalar", 0, "returned float"),
                                               ("ctrl_none", 2, "returned None"),
                                               ("ctrl_ndarray", 0, "returned an ndarray"),
                                               ("ctrl_short", 1, "shape (4,)"),
                                               ("ctrl_huge", 3, "1e+30 rad is beyond"),
                                               ("ctrl_sleep", 2, "no answer within 0.5 s")])
def test_run_keeps_the_rows_and_writes_the_log(tmp_path, capsys, attr, step, words):
    sc = "dallara_overtake_nominal"
    rc = main(["run", sc, "--controller", f"{MOD}:{attr}", "--steps", "8", "--call-timeout", "0.5",
               "--out-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in out + err
    line = [ln for ln in out.splitlines() if ln.startswith("RUN ENDED")]
    assert len(line) == 1 and f"at step {step} in controller" in line[0] and words in line[0]
    csvs = list((tmp_path / sc).glob("trajectory_*.csv"))
    assert len(csvs) == 1 and len(pd.read_csv(csvs[0])) == step
    log = (tmp_path / sc / "run.log").read_text()
    assert words in log and ("misbehaving.py" in log or "returned" in words or "shape" in words or "beyond" in words)


@pytest.mark.parametrize("argv", [["--controllers", "realtime", f"{MOD}:ctrl_raise_at_0"],
                                  ["--controllers", "realtime", "--plant", f"{MOD}:Faulty"]])
def test_compare_of_runs_that_end_at_their_first_step(tmp_path, capsys, argv):
    """One run, or every run (Faulty's default: the plant's step raises at step 0), ends at step 0."""
    sc = "dallara_overtake_nominal"
    rc = main(["compare", sc, *argv, "--steps", "6", "--every", "0", "--out-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in out + err and "at step 0" in out
    table = pd.read_csv(tmp_path / sc / "metrics.csv", index_col="controller")
    assert "error" in set(table.run_status) and (tmp_path / sc / "compare.log").exists()


def test_compare_keeps_the_other_controllers_rows(tmp_path, capsys):
    sc = "dallara_overtake_nominal"
    rc = main(["compare", sc, "--controllers", "realtime", f"{MOD}:ctrl_raise_at_5", "--steps", "10", "--every", "0",
               "--out-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in out + err and "at step 5" in out
    table = pd.read_csv(tmp_path / sc / "metrics.csv", index_col="controller")
    assert table.loc["realtime", "run_status"] == "completed" and table.loc[f"{MOD}:ctrl_raise_at_5", "run_status"] == "error"
    assert table.loc[f"{MOD}:ctrl_raise_at_5", "error_at_step"] == 5
    assert "PluginBug" in (tmp_path / sc / "compare.log").read_text()


@pytest.mark.parametrize("attr, reason", [("NoProblem", "exposes no problem"),
                                          ("WrongProblem", "exposes a dict as its problem")])
def test_crosscheck_of_a_controller_without_a_problem_says_so(tmp_path, capsys, attr, reason):
    rc = main(["crosscheck", "dallara_overtake_nominal", "--controller", f"{MOD}:{attr}", "--steps", "3",
               "--out-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in out + err and reason in out
    per = pd.read_csv(tmp_path / "dallara_overtake_nominal" / "crosscheck.csv")
    assert len(per) == 3 and (per.reference_status == "not exposed").all()


@pytest.mark.parametrize("attr, step", [("ctrl_raise_at_0", 0), ("ctrl_none", 2), ("ctrl_sleep", 2)])
def test_crosscheck_of_a_failing_controller_is_a_run_error(tmp_path, capsys, attr, step):
    rc = main(["crosscheck", "dallara_overtake_nominal", "--controller", f"{MOD}:{attr}", "--steps", "4",
               "--call-timeout", "0.5", "--out-dir", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in out + err and f"at step {step} in controller '{MOD}:{attr}'.step" in out
    per = pd.read_csv(tmp_path / "dallara_overtake_nominal" / "crosscheck.csv")
    assert len(per) == step
    assert (tmp_path / "dallara_overtake_nominal" / "crosscheck.log").exists()


def test_a_plant_in_a_scenario_file_is_named_by_the_file(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text(open(load_scenario("dallara_overtake_nominal").path).read()
                 + f'\n[plant]\nkind = "{MOD}:plant_factory_raises"\n')
    assert main(["run", str(f), "--steps", "2", "--out-dir", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{f}: field 'plant.kind': error in plant '{MOD}:plant_factory_raises'" in err and "PluginBug" in err


def test_the_plug_in_cases_number_at_least_300():
    n_checks = (len(GOOD_STATES) + len(BAD_STATES) + 18 + len(GOOD_MEASURES) + len(BAD_MEASURES) + len(GOOD_REPORTS)
                + len(BAD_REPORTS) + 2 * (len(M.CONTROLLER_FAULTS) - len(RAISING)))
    n_runs = 2 * len(PLANT_CASES) + 2 * len(CTRL_CASES) + 8 + 8 + 8 + 1 + 2 + 3 + 1
    assert n_checks + n_runs >= 300, (n_checks, n_runs)
