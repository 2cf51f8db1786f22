"""A sweep's runs as a worker meets them, in one process (no cluster).

1. The ``ci`` sweep's 24 runs in turn: the first (which builds the compiled plant and kernel, and the
   trims of its road) and the mean of the rest [s].
2. Runs that each bring a new model error (the ci sweep's first run with ``model_error.C_alpha``
   0.90, 0.91, ...), in a fresh compile cache: seconds per run after the first, and how many
   compiled libraries the cache gained for them.

    python bench/bench_sweep_runs.py [--new-errors 6]
"""
import argparse
import os
import tempfile
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"
os.environ["LATSTAB_CACHE_DIR"] = tempfile.mkdtemp(prefix="latstab-bench-")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--new-errors", type=int, default=6)
    args = ap.parse_args()
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)
    from comparison.sweep import execute_run, load_sweep
    spec = load_sweep("ci")
    times = []
    for r in spec["runs"]:
        t = time.perf_counter()
        row = execute_run(r)
        times.append(time.perf_counter() - t)
        assert row["status"] == "ok", row["error"]
    print(f"ci runs in one process: {sum(times):.2f} s (first {times[0]:.2f} s, the rest {sum(times[1:]) / 23:.3f} s "
          "each)")
    cache = os.environ["LATSTAB_CACHE_DIR"]
    before = len(os.listdir(cache))
    run = dict(spec["runs"][0])
    new = []
    for k in range(args.new_errors):
        run["model_error.C_alpha"] = round(0.90 + 0.01 * k, 2)
        t = time.perf_counter()
        row = execute_run(run)
        new.append(time.perf_counter() - t)
        assert row["status"] == "ok", row["error"]
    print(f"runs with a new model error: {', '.join(f'{t:.3f}' for t in new)} s; compiled libraries added to the "
          f"cache: {len(os.listdir(cache)) - before}")


if __name__ == "__main__":
    main()
