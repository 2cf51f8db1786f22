"""What the core did just before a control step changes what the step costs (BENCHMARKS.md).

One EV N = 10 control step (the bench's torque-vectoring case, its state after 20 closed-loop
steps) is timed 200 times after each of: nothing (back to back), one plant step (the closed
loop's 13 ms of RK4 in numpy), 13 ms of sleep, 13 ms of a busy Python loop, and a 32 MB array
sum: in blocks of 25 of a kind, the blocks in turn.  Every timed step solves the same problem from
the same previous plan.

    python bench/bench_context.py [--repeats 200]
"""
import argparse
import os
import sys
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

from comparison.bench_realtime import _case  # noqa: E402
from realtime import RealtimeMPC  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args(argv)
    p, plant, s, x, W, ref = _case("general_ev", 10)
    mpc = RealtimeMPC(p, s, backend="osqp", tol=1e-5)
    for k in range(20):
        res = mpc.step(x, W, ref(k))
        W = res.command
        x = plant.step(x, W, s.dt)
    big = np.random.default_rng(0).random(4_000_000)

    def spin(T=0.013):
        t = time.perf_counter()
        while time.perf_counter() - t < T:
            pass
    before = {"back to back": lambda: None, "after a plant step": lambda: plant.step(x, W, s.dt),
              "after 13 ms sleep": lambda: time.sleep(0.013), "after 13 ms busy Python loop": spin,
              "after a 32 MB array sum": lambda: big.sum()}
    # each kind in blocks of 25 steps (so that the step before is the same kind: its effect alone),
    # the blocks taken in turn, so that the machine's slow spells (seconds long here) fall on every
    # kind alike
    times = {label: [] for label in before}
    for _ in range(max(1, args.repeats // 25)):
        for label, pre in before.items():
            for _ in range(25):
                pre()
                times[label].append(mpc.step(x, W, ref(0)).step_time)
    print(f"{'before the step':32s} {'p50 ms':>8s} {'p90 ms':>8s}")
    for label, ts in times.items():
        t = np.array(ts) * 1e3
        print(f"{label:32s} {np.median(t):8.3f} {np.percentile(t, 90):8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
