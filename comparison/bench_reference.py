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
    if not args.skip_nlpsol:
        print("\nthe same NLPs by casadi.nlpsol('ipopt'), per Ipopt route (same start, options, iterations):")
        print(format_frame(against_nlpsol(args.scenario, args.steps), "Ipopt call: route vs nlpsol", 4))
    print(f"\nmachine: {machine()}")
    if args.out:
        from .tables import write_csv
        write_csv(df, args.out)
        print(f"wrote {args.out}")
    return 0


def against_nlpsol(scenario="dallara_overtake_nominal", steps=40) -> pd.DataFrame:
    """Each Ipopt route's call against ``casadi.nlpsol('ipopt')`` on the same NLPs, in one run.

    For each route (:data:`reference.ipopt_bridge.ROUTES`), the CFTOC and the NMPC each drive a
    closed loop; every step's NLP (its parameter vector, start point and warm-start multipliers)
    is recorded, then solved again, alternately by the route's session and by a separate nlpsol,
    from the same start with the same options.
    Rows: the medians of both Ipopt calls, their ratio, the iterations of both and the largest
    relative objective gap.
    """
    import casadi as ca

    from reference.ipopt_bridge import COLD, ROUTES, WARM, IpoptSession
    sc = load_scenario(scenario)
    rows = []
    for route in ROUTES:
        for kind in ("cftoc", "nmpc"):
            record = []
            original, init = IpoptSession.solve, IpoptSession.__init__

            def recording(self, *a, _orig=original, **k):
                res = _orig(self, *a, **k)
                record.append((self, self.last_start, res))
                return res

            def routed(self, *a, _init=init, _route=route, **k):
                k["route"] = _route
                _init(self, *a, **k)
            IpoptSession.solve, IpoptSession.__init__ = recording, routed
            try:
                run_closed_loop(sc, kind, steps=steps)
            finally:
                IpoptSession.solve, IpoptSession.__init__ = original, init
            session = record[-1][0]
            c = session.compiled
            x, p, f, g = c.expressions
            opts = {k: v for k, v in session.options.items()}
            solvers = {}
            bridge, theirs, it_b, it_t, gap = [], [], [], [], []
            for sess, (x0, pv, warm), _ in record[1:]:        # step 0 carries the model build
                if sess is not session:
                    continue
                key = warm is not None
                if key not in solvers:
                    o = {**opts, **(WARM if key else COLD)}
                    solvers[key] = ca.nlpsol("ref", "ipopt", {"x": x, "p": p, "f": f, "g": g},
                                             {"ipopt": o, "print_time": False, "error_on_fail": False})
                args = dict(x0=x0, p=pv, lbx=c.x_lb, ubx=c.x_ub, lbg=c.g_lb, ubg=c.g_ub)
                if warm:
                    args.update(lam_g0=warm["lagrange"], lam_x0=warm["zu"] - warm["zl"])
                # the route and nlpsol alternate on each NLP, from the same start: the machine's drift
                # falls on both
                session._last = (x0, warm["lagrange"], warm["zl"], warm["zu"]) if warm else None
                res = session.solve(x0=x0, p=pv)
                t0 = time.perf_counter()
                out = solvers[key](**args)
                theirs.append(time.perf_counter() - t0)
                bridge.append(res.solve_time)
                it_b.append(res.iterations)
                it_t.append(int(solvers[key].stats()["iter_count"]))
                gap.append(abs(float(out["f"]) - res.objective) / max(1.0, abs(res.objective)))
            b, t = np.median(bridge) * 1e3, np.median(theirs) * 1e3
            rows.append({"case": f"{kind} ({route})", "solves": len(bridge), "route_p50_ms": b, "nlpsol_p50_ms": t,
                         "ratio": b / t, "route_iters_p50": float(np.median(it_b)),
                         "nlpsol_iters_p50": float(np.median(it_t)), "max_rel_objective_gap": max(gap)})
    return pd.DataFrame(rows).set_index("case")
