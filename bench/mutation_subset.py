"""Judge mutants mutmut generated on a subset of its selected tests, two at a time.

A mutant that fails a subset of ``[tool.mutmut]``'s selected tests fails the whole selection: it is
killed.  One that passes the subset still needs the whole selection (``mutmut run NAME``).  This
runs each mutant the way mutmut does (its trampoline in ``mutants/``, picked by
``MUTANT_UNDER_TEST``; the mutation fixture of ``tests/conftest.py`` active), on the tests given,
stopping at the first failure; kills are kept with the sample's verdicts (``mutation_sample.py
--snapshot``), marked as judged on a subset.

    python bench/mutation_subset.py --unchecked --tests tests/vehicle tests/comparison/test_bad_inputs.py
"""
import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutation_sample import _function, _function_hashes, _read_snapshot, _write_snapshot, sample  # noqa: E402
from mutation_summary import ROOT  # noqa: E402

#: pytest options of [tool.mutmut]'s selection that a subset keeps
OPTIONS = ["-p", "no:cacheprovider", "-x", "-q", "-m", "not slow"]


def judge(name: str, tests: list, timeout: float) -> tuple[str, float]:
    """("killed" | "passed the subset" | "timeout", seconds) of one mutant on ``tests``."""
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", *OPTIONS, *tests], cwd=ROOT / "mutants",
                              env={**os.environ, "MUTANT_UNDER_TEST": name}, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0
    verdict = {0: "passed the subset", 1: "killed"}.get(proc.returncode, f"pytest exit {proc.returncode}")
    return verdict, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutant names (with --unchecked: the kept sample's unchecked ones)")
    ap.add_argument("--unchecked", action="store_true")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--tests", nargs="+", required=True, help="the test paths of the subset")
    args = ap.parse_args()
    tests = args.tests
    names = [n for n, v in sample(0, args.seed).items() if v == "not checked"] if args.unchecked else args.names
    if not names:
        raise SystemExit("give mutant names, or --unchecked")
    fh = _function_hashes()
    with ThreadPoolExecutor(max_workers=2) as pool:
        for name, (verdict, secs) in zip(names, pool.map(lambda n: judge(n, tests, args.timeout), names)):
            print(f"{verdict:>18}  {secs:6.1f} s  {name}", flush=True)
            if verdict == "killed":      # read, add, write at once: another judge may have written since
                snap = _read_snapshot(args.seed)
                snap[name] = {"verdict": "killed", "function_hash": fh.get(_function(name)), "judged_on": "subset"}
                _write_snapshot(args.seed, snap)


if __name__ == "__main__":
    main()
