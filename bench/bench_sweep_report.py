"""``latstab sweep-report`` on large synthetic sweeps: 100 000 rows in one Parquet file (a consolidated
sweep), and 10 000 rows as the sweep writes them (one part file each), first read and read again
(the report's cache of rows already read).

    python bench/bench_sweep_report.py [--rows 100000] [--parts 10000]
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "comparison"))
from test_sweep_report import fake_run  # noqa: E402

from comparison.sweep import write_row  # noqa: E402
from comparison.sweep_report import build, write  # noqa: E402


def rows(n, seed=1):
    rng = np.random.default_rng(seed)
    return [fake_run(i, rng.uniform(35, 60), rng.uniform(0.7, 1.0), rng.uniform(0.8, 1.2)) for i in range(n)]


def timed_report(folder, page):
    t0 = time.perf_counter()
    report = build(folder)
    t1 = time.perf_counter()
    write(report, page)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, report


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=100_000)
    ap.add_argument("--parts", type=int, default=10_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        one = Path(tmp) / "one"
        one.mkdir()
        pd.DataFrame(rows(args.rows)).to_parquet(one / "part-all.parquet", index=False)
        b, w, report = timed_report(one, Path(tmp) / "one_report" / "report.html")
        print(f"{args.rows} rows in one file: build {b:.2f} s, page and files {w:.2f} s, total {b + w:.2f} s; "
              f"{len(report.text().splitlines())} printed lines")
        parts = Path(tmp) / "parts"
        t0 = time.perf_counter()
        for r in rows(args.parts, seed=2):
            write_row(parts, r)
        print(f"{args.parts} part files written in {time.perf_counter() - t0:.1f} s")
        for label in ("first read", "read again (cached)"):
            b, w, _ = timed_report(parts, Path(tmp) / "parts_report" / "report.html")
            print(f"{args.parts} part files, {label}: build {b:.2f} s, page and files {w:.2f} s")


if __name__ == "__main__":
    main()
