"""Dask sweeps: deterministic rows, resumable after a kill, failures recorded as rows."""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from comparison.sweep import SweepFileError, TIMING_PREFIX, done_ids, load_sweep, read_results, run_sweep

ROOT = Path(__file__).resolve().parents[2]


def _values(df):
    cols = [c for c in df.columns if not c.startswith(TIMING_PREFIX)]
    return df[cols].sort_values("run_id").reset_index(drop=True)


def test_ci_sweep_same_rows_with_one_and_two_workers(tmp_path):
    """One spawned worker (a fresh interpreter each) and two forked ones (this process's copies) give
    the same rows."""
    spec = load_sweep("ci")
    assert len(spec["runs"]) >= 24
    one = run_sweep(spec, tmp_path / "one", workers=1, start_method="spawn")
    two = run_sweep(spec, tmp_path / "two", workers=2, start_method="fork")
    assert one["ran"] == two["ran"] == len(spec["runs"]) and one["errors"] == two["errors"] == 0
    a, b = read_results(tmp_path / "one"), read_results(tmp_path / "two")
    pd.testing.assert_frame_equal(_values(a), _values(b))
    assert (a.status == "ok").all() and a["max_abs_e_y"].gt(0).all()
    # resuming a finished sweep runs nothing
    again = run_sweep(spec, tmp_path / "two", workers=2)
    assert again["ran"] == 0 and again["skipped"] == len(spec["runs"])


def test_unknown_start_method_is_refused_before_a_cluster_starts(tmp_path):
    with pytest.raises(ValueError, match="start_method: 'thread' is not one of fork, spawn, forkserver"):
        run_sweep(load_sweep("ci"), tmp_path / "x", workers=1, start_method="thread")


def _wait_for_rows(out: Path, n: int, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if len(done_ids(out)) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"sweep ended early: {proc.stdout.read()}")
        time.sleep(0.05)
    raise AssertionError("sweep produced no rows in time")


def long_sweep(folder: Path) -> Path:
    """The ci sweep's 24 runs at ten times its steps (a few seconds each): long enough to be stopped
    mid-sweep however fast a run gets."""
    text = (ROOT / "data" / "sweeps" / "ci.toml").read_text()
    assert "steps = 40\n" in text
    f = folder / "long.toml"
    f.write_text(text.replace("steps = 40\n", "steps = 400\n"))
    return f


def _start_sweep(out: Path, workers: int, rows: int):
    """``latstab sweep`` of :func:`long_sweep` in its own process group, returned once ``rows`` rows exist."""
    cmd = [sys.executable, "-m", "comparison.cli", "sweep", str(long_sweep(out.parent)), "--workers", str(workers),
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    _wait_for_rows(out, rows, proc)
    return proc


def test_killed_sweep_loses_no_finished_row_and_resumes_the_rest(tmp_path):
    out = tmp_path / "res"
    proc = _start_sweep(out, workers=1, rows=5)
    os.killpg(proc.pid, signal.SIGKILL)     # the client, the scheduler and the worker, mid-sweep
    proc.wait()
    before = read_results(out)
    n_before = len(before)
    assert 5 <= n_before < 24 and (before.status == "ok").all()
    counts = run_sweep(load_sweep(long_sweep(tmp_path)), out, workers=2)
    assert counts["skipped"] == n_before and counts["ran"] == 24 - n_before
    after = read_results(out)
    assert len(after) == 24 and after.run_id.is_unique
    kept = after[after.run_id.isin(before.run_id)]
    pd.testing.assert_frame_equal(_values(kept), _values(before))


@pytest.mark.parametrize("n", [1, 2])
def test_killed_worker_loses_no_row(tmp_path, n):
    """A worker killed mid-sweep; with one worker every worker is lost at once, and the runs meant for
    it (restricted to its address) must reach the worker that replaces it."""
    import psutil
    out = tmp_path / "res"
    proc = _start_sweep(out, workers=n, rows=3)
    # the Dask worker processes: every child but multiprocessing's resource tracker (a forked worker
    # keeps the sweep's command line until it retitles itself "dask worker [address]")
    workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
               if "resource_tracker" not in " ".join(c.cmdline())]
    assert len(workers) == n, [c.cmdline() for c in workers]
    victim = workers[0]
    victim.kill()
    victim.wait(timeout=30)
    assert not victim.is_running()
    assert proc.wait(timeout=300) == 0, proc.stdout.read()
    rows = read_results(out)
    assert len(rows) == 24 and rows.run_id.is_unique and (rows.status == "ok").all()


def test_trajectories_are_kept_and_the_dataset_reads_with_pandas(tmp_path):
    sweep = tmp_path / "t.toml"
    sweep.write_text('scenario = "ev_torque_vectoring"\nsteps = 6\n[grid]\n"controller.N" = [5, 10]\n')
    run_sweep(load_sweep(sweep), tmp_path / "o", workers=1, trajectories=True)
    rows = pd.read_parquet(tmp_path / "o")                # the folder is one Parquet dataset
    assert len(rows) == 2 and set(rows["controller.N"]) == {5, 10}
    for rid in rows.run_id:
        traj = pd.read_parquet(tmp_path / "o" / "_trajectories" / f"{rid}.parquet")
        assert len(traj) == 6 and {"t", "r", "r_d", "torque_rl"} <= set(traj.columns)


def test_sweep_command_says_what_it_ran_and_what_it_skipped(tmp_path, capsys):
    """``latstab sweep``'s last line counts the runs written and skipped and their rate; a rerun of a
    finished sweep runs nothing at 0 runs per minute."""
    from comparison.cli import main
    sweep = tmp_path / "tiny.toml"
    sweep.write_text('name = "tiny"\nscenario = "ev_torque_vectoring"\nsteps = 3\n[grid]\n"controller.N" = [5, 10]\n')
    out = tmp_path / "o"
    line = r"tiny: 2 runs, {} already done, {} ran \(0 errors, 0 diverged\) in [0-9.]+ s \(({}) runs/min\); rows in {}$"
    assert main(["sweep", str(sweep), "--workers", "1", "--out", str(out)]) == 0
    first = capsys.readouterr().out.strip().splitlines()[-1]
    m = re.match(line.format(0, 2, "[0-9.]+", re.escape(str(out))), first)
    assert m and float(m.group(1)) > 0, first
    assert main(["sweep", str(sweep), "--workers", "1", "--out", str(out)]) == 0
    again = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.match(line.format(2, 0, r"0\.0", re.escape(str(out))), again), again


def test_failing_run_is_a_row_not_the_end(tmp_path, monkeypatch):
    """A run that fails while running (a user's plant raising) is an error row; the others go on.
    (Bad values, like a speed of 0.5 m/s, are refused when the sweep file is loaded.)"""
    (tmp_path / "boom.py").write_text(
        "from comparison.user_example import BicyclePlant\n\n"
        "class Boom(BicyclePlant):\n"
        "    calls = 0\n"
        "    def step(self, state, command, dt, env=None):\n"
        "        self.calls += 1\n"
        "        if self.calls == 3:\n"
        "            raise RuntimeError('boom')\n"
        "        return super().step(state, command, dt, env)\n")
    # the plugin's folder on the path of this process and of the workers it starts (not a chdir: the
    # workers of a mutation run find their configuration in the working directory)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    sweep = tmp_path / "bad.toml"
    sweep.write_text('scenario = "dallara_overtake_nominal"\nsteps = 5\n[grid]\nplant = ["latstab", "boom:Boom"]\n')
    counts = run_sweep(load_sweep(sweep), tmp_path / "o", workers=1)
    rows = read_results(tmp_path / "o").set_index("plant")
    assert counts["errors"] == 1 and rows.loc["boom:Boom", "status"] == "error" and "boom" in rows.loc["boom:Boom", "error"]
    assert rows.loc["latstab", "status"] == "ok"
    # the figures of the steps before the error, with where it ended; one schema for every part
    assert rows.loc["boom:Boom", "error_at_step"] == 2 and rows.loc["boom:Boom", "run_status"] == "error"
    assert "at step 2 in plant 'boom:Boom'.step" in rows.loc["boom:Boom", "error"]
    assert np.isfinite(rows.loc["boom:Boom", "rms_e_y"]) and rows.loc["latstab", "error_at_step"] != rows.loc["latstab", "error_at_step"]
    assert "RuntimeError: boom" in next((tmp_path / "o" / "_logs").glob("*.log")).read_text()
    whole = pd.read_parquet(tmp_path / "o")
    assert {"rms_e_y", "max_abs_RI", "within_margins"} <= set(whole.columns) and len(whole) == 2


@pytest.mark.parametrize("text, key", [
    ('scenario = "dallara_overtake_nominal"\n[grid]\n"run.sped" = [1.0]\n', "run.sped"),
    ('scenario = "dallara_overtake_nominal"\n[grid]\n"controller.horizon" = [1]\n', "controller.horizon"),
    ('scenario = "dallara_overtake_nominal"\n[random]\nn = 0\n', "random.n"),
    ('scenario = "dallara_overtake_nominal"\ncontrollers = ["fast"]\n', "controllers[0]"),
    ('scenario = "dallara_overtake_nominal"\nplant = "warp-drive"\n', "plant"),
    ('scenario = "dallara_overtake_nominal"\n[grid]\n"model_error.mass" = [1.0]\n', "model_error.mass"),
    ('scenario = "dallara_overtake_nominal"\n[random]\nseed = 1\n"run.speed" = [45.0, 50.0]\n', "random.n"),
    ('scenario = "dallara_overtake_nominal"\n[grid]\n"run.speed" = [45.0, 0.5]\n', "grid.run.speed[1]"),
])
def test_bad_sweep_files(tmp_path, text, key):
    """Each refusal names the file and the key."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(SweepFileError, match=re.escape(f"'{key}'")) as exc:
        load_sweep(path)
    assert str(path) in str(exc.value)


def test_a_missing_sweep_file_is_refused_by_name(tmp_path):
    with pytest.raises(SweepFileError, match=re.escape(f"{tmp_path / 'none.toml'}: file not found")):
        load_sweep(tmp_path / "none.toml")


def test_model_error_on_a_commonroad_plant_names_that_plant(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('scenario = "dallara_overtake_nominal"\nplant = "commonroad-st"\n[fixed]\n"model_error.C_alpha" = 0.9\n')
    with pytest.raises(SweepFileError, match="changes the latstab plant's vehicle; the plant here is commonroad-st$"):
        load_sweep(path)


def test_sweep_on_a_running_cluster_by_address(tmp_path):
    from dask.distributed import LocalCluster
    sweep = tmp_path / "s.toml"
    sweep.write_text('scenario = "dallara_overtake_nominal"\nsteps = 5\n[grid]\n"run.speed" = [45.0, 50.0]\n')
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster:
        counts = run_sweep(load_sweep(sweep), tmp_path / "o", scheduler=cluster.scheduler_address)
        assert counts["ran"] == 2 and counts["errors"] == 0
        # the runs were this cluster's tasks (not a LocalCluster of the sweep's own)
        assert cluster.scheduler.task_prefixes["run"].state_counts["forgotten"] >= 2
        # the user's cluster is left running: it still takes work after the sweep
        from dask.distributed import Client
        with Client(cluster.scheduler_address) as client:
            assert client.submit(lambda v: v + 1, 41).result(timeout=30) == 42
            assert len(client.scheduler_info()["workers"]) == 1
    assert len(read_results(tmp_path / "o")) == 2


def test_resume_after_a_kill_at_each_point_of_a_runs_life(tmp_path):
    """A sweep killed while run k was in flight, after its trajectory but before its row, halfway
    through writing its row or its trajectory, or after its row: resuming reruns exactly the runs
    without a finished row, reads no temporary file, and ends with the rows and trajectories of an
    uninterrupted sweep."""
    spec = load_sweep("ci")
    spec = {**spec, "runs": spec["runs"][:5]}
    ids = [r["run_id"] for r in spec["runs"]]
    full = tmp_path / "full"
    run_sweep(spec, full, workers=1, trajectories=True)
    ref = read_results(full)
    out = tmp_path / "killed"
    (out / "_trajectories").mkdir(parents=True)

    def copy(src, dst, truncate=False):
        data = src.read_bytes()
        dst.write_bytes(data[: len(data) // 2] if truncate else data)
    row = lambda rid: full / f"part-{rid}.parquet"                          # noqa: E731
    traj = lambda rid: full / "_trajectories" / f"{rid}.parquet"            # noqa: E731
    # run 0: finished (row and trajectory); run 1: in flight, nothing written
    copy(row(ids[0]), out / f"part-{ids[0]}.parquet")
    copy(traj(ids[0]), out / "_trajectories" / f"{ids[0]}.parquet")
    # run 2: its trajectory written, then the kill before its row
    copy(traj(ids[2]), out / "_trajectories" / f"{ids[2]}.parquet")
    # run 3: killed halfway through writing its row (a truncated temporary file)
    copy(traj(ids[3]), out / "_trajectories" / f"{ids[3]}.parquet")
    copy(row(ids[3]), out / f".part-{ids[3]}.parquet.tmp", truncate=True)
    # run 4: killed halfway through writing its trajectory
    copy(traj(ids[4]), out / "_trajectories" / f".{ids[4]}.parquet.tmp", truncate=True)
    assert done_ids(out) == {ids[0]}
    counts = run_sweep(spec, out, workers=1, trajectories=True)
    assert counts["skipped"] == 1 and counts["ran"] == 4 and counts["errors"] == 0
    after = read_results(out)
    pd.testing.assert_frame_equal(_values(after), _values(ref))
    assert sorted(p.stem for p in (out / "_trajectories").glob("*.parquet")) == sorted(ids)
    for rid in ids:
        pd.testing.assert_frame_equal(pd.read_parquet(out / "_trajectories" / f"{rid}.parquet").drop(
            columns=["solve_time", "step_time"]), pd.read_parquet(traj(rid)).drop(columns=["solve_time", "step_time"]))
    assert not list(out.glob(".part-*")) and not list((out / "_trajectories").glob(f".{ids[4]}*"))


def test_a_run_executed_here_is_the_closed_loop_it_names(tmp_path):
    """execute_run in this process (a worker runs the same function): its row's metrics are those of
    the closed loop of its parameters run directly, on its plant, with its plant's model error; a
    bad run is an error row naming the exception."""
    from comparison.closed_loop import run_closed_loop
    from comparison.metrics import trajectory_metrics
    from comparison.sweep import apply_params, execute_run
    sweep = tmp_path / "s.toml"
    sweep.write_text('scenario = "dallara_overtake_nominal"\nsteps = 4\nplant = "latstab-python"\n'
                     '[fixed]\n"model_error.C_alpha" = 0.9\n"controller.N" = 10\n')
    params = load_sweep(sweep)["runs"][0]
    row = execute_run(params)
    assert row["status"] == "ok" and row["error"] == "" and row["plant"] == "latstab-python"
    sc, plant_vehicle = apply_params(params)
    assert plant_vehicle.C_alpha == pytest.approx(0.9 * sc.vehicle.C_alpha)
    df = run_closed_loop(sc, "realtime", steps=4, plant_params=plant_vehicle, plant="latstab-python")
    direct = trajectory_metrics(df, sc)
    for key in ("rms_e_y", "max_abs_alpha", "final_y", "max_abs_RI"):
        assert row[key] == pytest.approx(direct[key], rel=1e-12, abs=1e-15), key
    assert row[TIMING_PREFIX + "step_p50_ms"] > 0 and row[TIMING_PREFIX + "step_max_ms"] >= row[TIMING_PREFIX + "step_p50_ms"]
    bad = execute_run({**params, "controller": "no-such-controller"})
    assert bad["status"] == "error" and bad["error"].startswith("ValueError: ")
    # the row's plant is the one run: CommonRoad's single-track model, not the scenario's own
    sweep.write_text('scenario = "dallara_overtake_nominal"\nsteps = 4\nplant = "commonroad-st"\n'
                     '[fixed]\n"controller.N" = 10\n')
    params = load_sweep(sweep)["runs"][0]
    row = execute_run(params)
    sc, _ = apply_params(params)
    cr = trajectory_metrics(run_closed_loop(sc, "realtime", steps=4, plant="commonroad-st"), sc)
    own = trajectory_metrics(run_closed_loop(sc, "realtime", steps=4), sc)
    assert row["status"] == "ok" and row["final_y"] == pytest.approx(cr["final_y"], rel=1e-12)
    assert abs(cr["final_y"] - own["final_y"]) > 1e-9


def test_a_sweep_beside_another_cluster_prints_no_port_warning(tmp_path):
    """A cluster already on the default dashboard port (8787) does not make a sweep warn: its
    scheduler's HTTP server takes a free local port (a warning would be a second stderr line beside
    the progress bar)."""
    import socket
    import warnings
    holder = socket.socket()
    try:
        holder.bind(("0.0.0.0", 8787))
        holder.listen()
    except OSError:
        pass                                  # something already holds it: the same situation
    spec = load_sweep("ci")
    spec["runs"] = spec["runs"][:1]
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert run_sweep(spec, tmp_path / "o", workers=1)["ran"] == 1
    finally:
        holder.close()
    assert not [w for w in caught if "already in use" in str(w.message)], [str(w.message) for w in caught]
