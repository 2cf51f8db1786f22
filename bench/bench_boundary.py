"""What the boundary around a plug-in's calls (comparison.boundary) costs a closed loop.

1. One call of a function that does nothing, bare and through ``Boundary.call`` (main thread: two
   ``setitimer`` calls around it; a worker thread: the watchdog's arm and disarm) [us].
2. The whole closed loop of a shipped scenario (the realtime controller), whose every step makes four
   such calls (measure, the controller's step, report, the plant's step): the loop's time per step
   against the boundary's four calls [us].

Rounds alternate so that the machine's noise falls on both sides alike.

    python bench/bench_boundary.py [--scenario dallara_overtake_nominal] [--rounds 5]
"""
import argparse
import os
import statistics
import threading
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"


def per_call(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="dallara_overtake_nominal")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=200_000)
    args = ap.parse_args()
    from comparison.boundary import Boundary
    from comparison.closed_loop import run_closed_loop
    from vehicle.scenarios import load_scenario

    def noop():
        return None

    bare, main_t, thread_t = [], [], []
    with Boundary(300.0) as guard:
        for _ in range(args.rounds):
            bare.append(per_call(noop, args.calls))
            main_t.append(per_call(lambda: guard.call("plant 'x'", "step", noop), args.calls))
    for _ in range(args.rounds):
        out = {}

        def worker():
            with Boundary(300.0) as g:
                out["t"] = per_call(lambda: g.call("plant 'x'", "step", noop), args.calls // 4)
        t = threading.Thread(target=worker)
        t.start()
        t.join()
        thread_t.append(out["t"])
    print(f"one call [us], median of {args.rounds} rounds (min-max):")
    for label, v in (("bare", bare), ("Boundary.call, main thread", main_t), ("Boundary.call, worker thread", thread_t)):
        print(f"  {label:30s} {statistics.median(v):7.2f}  ({min(v):.2f}-{max(v):.2f})")

    sc = load_scenario(args.scenario)
    run_closed_loop(sc, "realtime")                      # compiled functions and trims built
    loops = []
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        df = run_closed_loop(sc, "realtime")
        loops.append((time.perf_counter() - t0) / len(df) * 1e6)
    over = 4 * (statistics.median(main_t) - statistics.median(bare))
    step = statistics.median(loops)
    print(f"{args.scenario}: closed loop {step:.0f} us per step (median of {args.rounds} runs, "
          f"{min(loops):.0f}-{max(loops):.0f}); the boundary's 4 calls {over:.1f} us = {100 * over / step:.2f} %")


if __name__ == "__main__":
    main()
