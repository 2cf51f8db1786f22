"""``latstab bench reference``: per-step reference re-solves inside a closed loop.

The CFTOC and the NMPC each drive the nonlinear plant (Dallara, N = 50, the
nominal overtake); every step re-solves the persistent Pyomo model with
Ipopt.  In the same run, a rebuild-everything variant (a new Pyomo model and
Ipopt session per step, as the paper's authors did) is timed on the same
problems.
"""
from __future__ import annotations

import time

import numpy as np
import pandas as pd

from vehicle.scenarios import load_scenario

from .bench_realtime import machine
from .closed_loop import run_closed_loop
from .crosscheck import RecordingController
from .tables import format_frame


def _stats(name, t, extra=None):
    ms = np.asarray(t) * 1e3
    row = {"case": name, "steps": len(ms), "p50_ms": np.median(ms), "p99_ms": np.percentile(ms, 99),
           "max_ms": ms.max()}
    row.update(extra or {})
    return row


def run_bench(scenario="dallara_overtake_nominal", steps=60, rebuild_steps=10, progress=None) -> pd.DataFrame:
    sc = load_scenario(scenario)
    rows = []
    for i, kind in enumerate(("cftoc", "nmpc")):
        t0 = time.perf_counter()
        df = run_closed_loop(sc, kind, steps=steps, progress=progress)
        wall = time.perf_counter() - t0
        # step 0 carries the one-time model build and translation
        rows.append(_stats(f"{kind} persistent (Ipopt solve)", df.solve_time.iloc[1:],
                           {"not_optimal": int((df.status != "optimal").sum()),
                            "step_p50_ms": df.step_time.iloc[1:].median() * 1e3,
                            "first_step_s": df.step_time.iloc[0], "loop_s": wall}))
    from reference.cftoc import solve_rebuilding
    rec = RecordingController(sc.vehicle, sc.settings)
    run_closed_loop(sc, rec, steps=rebuild_steps)
    times = []
    for r in rec.record:
        t0 = time.perf_counter()
        solve_rebuilding(r.problem)
        times.append(time.perf_counter() - t0)
    rows.append(_stats("cftoc rebuilt every step (model + translation + solve)", times))
    return pd.DataFrame(rows).set_index("case")


def run(args) -> int:
    if args.out:
        from .cli_values import output_file
        output_file(args.out, "--out")
    from .progress import Progress
    bar = Progress("bench reference")
    df = run_bench(args.scenario, args.steps, args.rebuild_steps, progress=bar.update)
    bar.close()
    print(format_frame(df, f"reference re-solves, {args.scenario} (Dallara, N = 50)", 4))
    print(f"\nmachine: {machine()}")
    if args.out:
        from .tables import write_csv
        write_csv(df, args.out)
        print(f"wrote {args.out}")
    return 0
