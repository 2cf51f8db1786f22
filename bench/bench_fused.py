"""The whole realtime ``step()`` call with and without the one-call path, in turn, in one process.

For each round and each way (``RealtimeMPC.fused`` True, then False), the realtime controller drives
``dallara_overtake_nominal`` and ``ev_torque_vectoring_limit`` in closed loop on the compiled plant,
and every ``step()`` call is timed from outside; the first call of a loop (it computes the
pre-stabilizing gain) is excluded, and one closed loop of each way runs first to fill caches.  The
C time of the one-call steps (``latstab_step`` alone) is reported beside.

    python bench/bench_fused.py [--rounds 5]
"""
import argparse
import os
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

SCENARIOS = ("dallara_overtake_nominal", "ev_torque_vectoring_limit")


def loop(name: str, fused: bool) -> tuple[np.ndarray, np.ndarray]:
    """(every step call [ms], every latstab_step call [ms]) of one closed loop."""
    from comparison.closed_loop import run_closed_loop
    from comparison.controllers import make_controller
    from realtime import kernel
    from vehicle.scenarios import load_scenario
    sc = load_scenario(name)
    ctrl = make_controller("realtime", sc)
    mpc, calls, c_calls = ctrl.mpc, [], []
    mpc.fused = fused
    inner = mpc.step
    kernel.available()
    c_step = kernel._STEP

    def timed_c(*a):
        t0 = time.perf_counter()
        rc = c_step(*a)
        c_calls.append(time.perf_counter() - t0)
        return rc

    def timed(*a, **k):
        t0 = time.perf_counter()
        r = inner(*a, **k)
        calls.append(time.perf_counter() - t0)
        return r
    mpc.step = timed
    kernel._STEP = timed_c
    try:
        run_closed_loop(sc, ctrl)
    finally:
        kernel._STEP = c_step
    return np.array(calls[1:]) * 1e3, np.array(c_calls) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    from comparison.bench_realtime import machine
    print(machine())
    for name in SCENARIOS:
        for fused in (True, False):
            loop(name, fused)
    print("step() call [ms]: p50 / p99 / max; one call: the path through latstab_step, "
          "chain: RealtimeMPC.fused = False")
    for r in range(args.rounds):
        cells = []
        for name in SCENARIOS:
            for fused in (True, False):
                calls, c = loop(name, fused)
                cell = f"{name[:12]} {'one call' if fused else 'chain'}: {np.median(calls):.3f} / " \
                       f"{np.percentile(calls, 99):.3f} / {calls.max():.3f}"
                if fused:
                    cell += f" (C {np.median(c):.3f})"
                cells.append(cell)
        print(f"round {r + 1}: " + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
