"""``latstab bench realtime``: per-step timing of the realtime MPC in closed loop.

One control step is what the controller does between two samples:
linearize + build + condense + update + solve (``StepResult.step_time``).
Each case runs the controller against the nonlinear plant on a manoeuvre
(Dallara: path-model lane change 3 m right and back at 50 m/s; EV: the
paper's torque-vectoring yaw-rate request at 80 km/h), once per backend, and
in the same run a naive implementation that rebuilds the QP symbolically and
creates a new solver every step (what the paper's authors did).
"""
from __future__ import annotations

import platform
import time
from contextlib import contextmanager

import numpy as np
import pandas as pd

import vehicle as V
from realtime import BACKENDS, RealtimeMPC
from realtime.naive import solve_naive
from vehicle.problem import build_problem, paper_settings

from .tables import format_frame


def _case(vehicle: str, N: int):
    p = V.load_vehicle(vehicle)
    plant = V.Plant(p, V.make_tire(p))
    if p.model == "general_ev":
        u = 80 / 3.6
        s = paper_settings(p, N=N)
        x = plant.state_vector(u=u)
        W0 = np.array([0, 0, 0, 0, 100.0, 0, 100.0, 0])
        r_d = V.desired_yaw_rate(p.replace(k_us_d=0.0), u, 0.15)
        ref = lambda k: np.array([0, r_d, 0, 0, *(4 * [u / p.R_w])])
        W0[1] = W0[3] = 0.0
    else:
        s = paper_settings(p, N=N, path_model=True)
        x = plant.state_vector(u=50.0)
        W0 = np.zeros(8)
        ref = lambda k: np.array([-3.0 if (k // 60) % 2 == 0 else 0.0, 0, 0, 0, 0, 0])
    return p, plant, s, x, W0, ref


#: bench variants of the osqp backend: the compiled kernel off, or OSQP alone
VARIANTS = ("osqp-numpy", "osqp-only")


@contextmanager
def _condensing(backend: str):
    """The realtime backend name for a bench row, and the kernel switch for it.

    ``osqp-numpy`` is osqp with the compiled kernel switched off (numpy linearization and
    condensing, the shortcuts in numpy): the same run's A/B of the kernel.
    ``osqp-only`` is OSQP alone: compiled condensing, but none of the exact shortcuts
    (unconstrained optimum, dual active set, previous active set) and no qpOASES rescue.
    """
    from realtime import kernel
    before = kernel.enabled
    kernel.enabled = backend != "osqp-numpy"
    try:
        yield "osqp" if backend in VARIANTS else backend
    finally:
        kernel.enabled = before


def _configure(mpc, backend: str) -> None:
    if backend == "osqp-only":
        mpc.backend.only_osqp()


def time_realtime(vehicle: str, N: int, backend: str, steps: int) -> dict:
    """Closed-loop per-step times [s] and solver statistics of one backend."""
    p, plant, s, x, W, ref = _case(vehicle, N)
    times, iters, bad, rescued = [], [], 0, 0
    phases: dict = {}
    with _condensing(backend) as name:
        mpc = RealtimeMPC(p, s, backend=name, tol=1e-5 if name == "osqp" else 1e-7)
        _configure(mpc, backend)
        for k in range(steps):
            res = mpc.step(x, W, ref(k))
            times.append(res.step_time)
            iters.append(res.iterations)
            bad += res.status != "optimal"
            rescued += "rescued" in res.flags
            if k:
                ph = res.solution.phase if res.solution is not None else "fallback"
                phases[ph or "solver"] = phases.get(ph or "solver", 0) + 1
            W = res.command
            x = plant.step(x, W, s.dt)
    return {"times": np.array(times[1:]), "iterations": np.array(iters[1:]), "not_optimal": bad,
            "setup": times[0], "rescued": rescued,
            "phases": ", ".join(f"{k} {v}" for k, v in sorted(phases.items(), key=lambda kv: -kv[1]))}


def time_scenario(name: str, backend: str, tol: float | None = None) -> dict:
    """Per-step times [s] of the realtime controller driving a shipped scenario's closed loop."""
    from vehicle.scenarios import load_scenario
    from .closed_loop import run_closed_loop
    from .controllers import RealtimeController
    sc = load_scenario(name)
    with _condensing(backend) as name:
        tol = tol if tol is not None else (1e-5 if name == "osqp" else 1e-7)
        ctrl = RealtimeController(sc.vehicle, sc.settings, backend=name, tol=tol)
        _configure(ctrl.mpc, backend)
        df = run_closed_loop(sc, ctrl)
    t = df.step_time.to_numpy()[1:]                     # the first step sets the solver up
    return {"vehicle": sc.name, "N": sc.settings.N, "times": t,
            "iterations": df.iterations.to_numpy()[1:], "not_optimal": int((df.status != "optimal").sum()),
            "rescued": int(df["flags"].str.contains("rescued").sum()),
            "phases": ", ".join(f"{k} {v}" for k, v in df.phase.iloc[1:].value_counts().items())}


def time_naive(vehicle: str, N: int, steps: int) -> dict:
    """Per-step times [s] of the rebuild-everything baseline in the same closed loop."""
    p, plant, s, x, W, ref = _case(vehicle, N)
    tire = V.make_tire(p)
    times, bad = [], 0
    for k in range(steps):
        t0 = time.perf_counter()
        prob = build_problem(p, s, x, W, ref(k), tire=tire)
        u, info = solve_naive(prob)
        times.append(time.perf_counter() - t0)
        bad += not info["success"]
        W = prob.W0 + prob.G @ u[0]
        x = plant.step(x, W, s.dt)
    return {"times": np.array(times), "not_optimal": bad}


def _row(vehicle, N, backend, t, iters=None, bad=0, rescued=0):
    ms = t * 1e3
    return {"vehicle": vehicle, "N": N, "backend": backend, "steps": len(t),
            "p50_ms": np.median(ms), "p99_ms": np.percentile(ms, 99), "p99.9_ms": np.percentile(ms, 99.9),
            "max_ms": ms.max(), "rate_Hz": 1e3 / np.median(ms),
            "iters_p50": float(np.median(iters)) if iters is not None else np.nan, "not_optimal": int(bad),
            "rescued": int(rescued)}


def run_bench(vehicles=("dallara_av21", "general_ev"), horizons=(10, 50), backends=BACKENDS, steps: int = 300,
              naive_steps: int = 30, progress=None) -> pd.DataFrame:
    """Benchmark table: one row per (vehicle, N, backend), plus the naive baseline and speedup."""
    rows = []
    cases = [(v, N) for v in vehicles for N in horizons]
    total = len(cases) * (len(backends) + (1 if naive_steps else 0))
    done = 0
    for v, N in cases:
        base = None
        for b in backends:
            r = time_realtime(v, N, b, steps)
            rows.append(_row(v, N, b, r["times"], r["iterations"], r["not_optimal"], r["rescued"]))
            rows[-1]["phases"] = r["phases"] if b.startswith("osqp") else ""
            if b == "osqp":
                base = np.median(r["times"])
            done += 1
            if progress:
                progress(done, total, f"{v} N={N} {b}")
        if naive_steps:
            r = time_naive(v, N, naive_steps)
            row = _row(v, N, "naive rebuild (osqp)", r["times"], None, r["not_optimal"])
            row["speedup_vs_naive"] = np.nan
            rows.append(row)
            if base:
                for rr in rows:
                    if rr["vehicle"] == v and rr["N"] == N and rr["backend"] == "osqp":
                        rr["speedup_vs_naive"] = np.median(r["times"]) / base
            done += 1
            if progress:
                progress(done, total, f"{v} N={N} naive")
    return pd.DataFrame(rows)


def machine() -> str:
    """One line naming the machine and library versions."""
    import casadi
    import osqp
    return (f"{platform.processor() or platform.machine()}, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}, osqp {osqp.__version__}, "
            f"casadi {casadi.__version__}")


def run(args) -> int:
    if args.out:
        from .cli_values import output_file
        output_file(args.out, "--out")
    from .progress import Progress
    bar = Progress("bench realtime")
    if args.scenario:
        rows = []
        for i, b in enumerate(args.backend):
            r = time_scenario(args.scenario, b)
            rows.append(_row(r["vehicle"], r["N"], b, r["times"], r["iterations"], r["not_optimal"], r["rescued"]))
            rows[-1]["phases"] = r["phases"] if b.startswith("osqp") else ""
            bar.update(i + 1, len(args.backend), f"{args.scenario} {b}")
        df = pd.DataFrame(rows)
    else:
        df = run_bench(tuple(args.vehicle), tuple(args.N), tuple(args.backend), args.steps, args.naive_steps,
                       progress=bar.update)
    bar.close()
    cols = ["vehicle", "N", "backend", "steps", "p50_ms", "p99_ms", "p99.9_ms", "max_ms", "rate_Hz", "iters_p50",
            "not_optimal", "rescued"] + (["speedup_vs_naive"] if "speedup_vs_naive" in df else [])
    print(format_frame(df[cols].set_index(["vehicle", "N", "backend"]), digits=4))
    if "phases" in df:
        print("\nhow the osqp rows' steps were solved (unconstrained, dual, active-set: exact shortcuts; "
              "hard, soft: OSQP; rescue: qpOASES; fallback: shifted plan):")
        for _, r in df[df.phases.fillna("") != ""].iterrows():
            print(f"  {r.vehicle} N={r.N} {r.backend}: {r.phases}")
    from realtime import kernel
    print(f"\nmachine: {machine()}; threads: 1 (OMP/OPENBLAS/MKL_NUM_THREADS)")
    print(f"condensing (osqp rows): {'compiled kernel' if kernel.available() else kernel.status}")
    if args.out:
        from .tables import write_csv
        write_csv(df, args.out, index=False)
        print(f"wrote {args.out}")
    return 0
