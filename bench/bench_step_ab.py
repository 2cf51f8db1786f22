"""The whole realtime ``step()`` call on two checkouts of latstab, in turn, in one run.

Each round runs, for each checkout, a fresh process that drives the realtime controller through
``dallara_overtake_nominal`` and ``ev_torque_vectoring_limit`` in closed loop twice (the second loop is
reported: the first fills caches) and times every ``RealtimeMPC.step()`` call from outside; the first
call is excluded.  Each checkout keeps its own compile cache.

    git worktree add ../latstab-before <commit>
    python bench/bench_step_ab.py ../latstab-before . [--rounds 3] [--scenarios NAME ...]

Each checkout reads the scenario files of its own ``data/scenarios`` (their keys may differ).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

SCENARIOS = ("dallara_overtake_nominal", "ev_torque_vectoring_limit")


def time_step_calls(names=SCENARIOS) -> dict:
    """{scenario: (p50, p99, max) [ms]} of every ``RealtimeMPC.step()`` call, timed from outside, in
    the second of two closed loops (the first fills caches), the first call excluded; latstab is
    imported from whichever checkout is first on ``sys.path``."""
    import time

    import numpy as np

    from comparison.closed_loop import run_closed_loop
    from comparison.controllers import make_controller
    from vehicle.scenarios import load_scenario
    out = {}
    for name in names:
        sc = load_scenario(name)
        name = sc.name
        for _ in range(2):
            ctrl = make_controller("realtime", sc)
            mpc, calls = ctrl.mpc, []
            inner = mpc.step

            def timed(*a, _inner=inner, _calls=calls, **k):
                t0 = time.perf_counter()
                r = _inner(*a, **k)
                _calls.append(time.perf_counter() - t0)
                return r
            mpc.step = timed
            run_closed_loop(sc, ctrl)
        c = np.array(calls[1:]) * 1e3
        out[name] = (float(np.median(c)), float(np.percentile(c, 99)), float(c.max()))
    return out


#: a fresh process for one checkout: latstab from argv[1], this script's function from argv[2], the
#: scenarios (names in that checkout's data/scenarios) from argv[3:]
CHILD = """
import json, os, sys
sys.path.insert(0, sys.argv[1])
sys.path.insert(1, sys.argv[2])
from bench_step_ab import time_step_calls
names = [os.path.join(sys.argv[1], "data", "scenarios", n + ".toml") for n in sys.argv[3:]]
print(json.dumps(time_step_calls(names)))
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs=2, help="two checkouts (before, after)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), help="scenario names (default: %(default)s)")
    args = ap.parse_args()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    caches = {root: tempfile.mkdtemp(prefix="latstab-ab-") for root in args.roots}
    for r in range(args.rounds):
        for root in args.roots:
            proc = subprocess.run([sys.executable, "-c", CHILD, os.path.abspath(root),
                                   os.path.dirname(os.path.abspath(__file__)), *args.scenarios], capture_output=True,
                                  text=True, cwd=tempfile.gettempdir(), env={**env, "LATSTAB_CACHE_DIR": caches[root]})
            if proc.returncode:
                sys.exit(f"{root}: {proc.stderr.strip().splitlines()[-1]}")
            res = json.loads(proc.stdout.strip().splitlines()[-1])
            cells = "  ".join(f"{k}: p50 {v[0]:.3f} p99 {v[1]:.3f} max {v[2]:.3f} ms" for k, v in res.items())
            print(f"round {r + 1} {root}: {cells}")


if __name__ == "__main__":
    main()
