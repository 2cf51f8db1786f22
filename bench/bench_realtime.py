"""Realtime MPC benchmark (issue 3): per-step p50/p99/p99.9/max, both vehicles, N = 10 and 50,
each backend, and the naive rebuild-every-step baseline in the same run.

    python bench/bench_realtime.py [--steps 300] [--out bench/results/realtime.csv]

Any ``latstab bench realtime`` option is accepted; this script pins one thread.
"""
import os
import sys

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

from comparison.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["bench", "realtime", *sys.argv[1:]]))
