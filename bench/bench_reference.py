"""Reference benchmark (issue 4): CFTOC and NMPC re-solved every step inside a closed loop
(Dallara, N = 50), beside a CFTOC rebuilt from scratch every step.

    python bench/bench_reference.py [--steps 60] [--out bench/results/reference.csv]
"""
import sys

from comparison.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "reference", *sys.argv[1:]]))
