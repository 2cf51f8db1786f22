"""A per-module table of a mutmut run's verdicts so far, read from ``mutants/**/*.meta``.

``mutmut run`` keeps each mutant's verdict as it goes and resumes where it stopped, so this can be
read during a run or after an interrupted one.  Killed counts kills, timeouts and segfaults (each
a test run the mutant broke); the score is killed over killed plus survived (mutants reached by
no selected test and those not yet checked are counted apart).

    python bench/mutation_summary.py [--by package|module] [--survivors PATTERN]
"""
import argparse
import fnmatch
import json
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: mutmut 3's exit codes (mutmut/stats.py), folded to four verdicts
VERDICT = {1: "killed", 3: "killed", 36: "killed", -24: "killed", 24: "killed", 152: "killed", 255: "killed",
           -11: "killed", -9: "killed", 0: "survived", 5: "no tests", 33: "no tests", None: "not checked"}


def verdicts(root: Path = ROOT):
    """{mutant name: verdict} of every mutant mutmut generated."""
    out = {}
    for meta in sorted((root / "mutants").rglob("*.meta")):
        data = json.loads(meta.read_text())
        for name, code in data.get("exit_code_by_key", {}).items():
            out[name] = VERDICT.get(code, "suspicious")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--by", choices=("package", "module"), default="module")
    ap.add_argument("--survivors", metavar="PATTERN", help="list the surviving mutants whose names match")
    args = ap.parse_args()
    v = verdicts()
    if not v:
        raise SystemExit("no mutants/ here: run `mutmut run` first")
    if args.survivors:
        for name in sorted(n for n, s in v.items() if s == "survived" and fnmatch.fnmatch(n, args.survivors)):
            print(name)
        return
    groups: dict[str, Counter] = {}
    for name, verdict in v.items():
        module = name.split(".x_")[0].split(".xǁ")[0]
        key = module.split(".")[0] if args.by == "package" else module
        groups.setdefault(key, Counter())[verdict] += 1
    cols = ("killed", "survived", "no tests", "not checked", "suspicious")
    print(f"| {args.by} | " + " | ".join(cols) + " | score of checked |")
    print("|---|" + "---|" * (len(cols) + 1))
    total = Counter()
    for key in sorted(groups):
        c = groups[key]
        total.update(c)
        checked = c["killed"] + c["survived"]
        score = f"{100 * c['killed'] / checked:.1f} %" if checked else "-"
        print(f"| {key} | " + " | ".join(str(c[k]) for k in cols) + f" | {score} |")
    checked = total["killed"] + total["survived"]
    score = f"{100 * total['killed'] / checked:.1f} %" if checked else "-"
    print("| all | " + " | ".join(str(total[k]) for k in cols) + f" | {score} |")


if __name__ == "__main__":
    main()
