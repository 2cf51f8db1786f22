"""A uniform random sample of the mutants mutmut generated, for a score estimate in minutes.

The whole run over the named packages is about 18,000 mutants, about 9 hours on 2 cores here. A
uniform sample of n of them estimates the whole run's score within about 1.96 sqrt(s (1 - s) / n)
(95 %).  Prints the sampled names that have no verdict yet (to pass to ``mutmut run``), or, with
``--report``, the sample's verdicts, its score with that interval, and its survivors.

    python bench/mutation_sample.py --n 700 --seed 2026 > names.txt     # the kept sample's unchecked names
    mutmut run --max-children 2 $(cat names.txt)
    python bench/mutation_sample.py --n 700 --seed 2026 --report
"""
import argparse
import json
import math
import random
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutation_summary import ROOT, verdicts  # noqa: E402


def kept(seed: int) -> Path:
    """The file that keeps the names of seed's sample (``--draw`` writes it)."""
    return Path(__file__).resolve().parent / f"mutation_sample_{seed}.txt"


def draw(n: int, seed: int) -> list:
    """n mutant names drawn uniformly without replacement from those mutmut generated (sorted first,
    so the draw depends on the seed and the generated mutants only)."""
    names = sorted(verdicts())
    return sorted(random.Random(seed).sample(names, min(n, len(names))))


def _function(name: str) -> str:
    return name.rsplit("__mutmut_", 1)[0]


def _function_hashes() -> dict:
    """mutmut's hash of each mutated function's source, as of its last run."""
    stats = ROOT / "mutants" / "mutmut-stats.json"
    return json.loads(stats.read_text()).get("function_hashes", {}) if stats.exists() else {}


def _snapshot_path(seed: int) -> Path:
    return kept(seed).with_suffix(".verdicts.json")


def _read_snapshot(seed: int) -> dict:
    path = _snapshot_path(seed)
    return json.loads(path.read_text()) if path.exists() else {}


def _write_snapshot(seed: int, snap: dict) -> None:
    _snapshot_path(seed).write_text(json.dumps(dict(sorted(snap.items())), indent=1) + "\n")


def snapshot(seed: int) -> int:
    """Keep the sample's decided verdicts, each with the hash of its function's source, beside the
    names (merged into what is kept: a newer verdict replaces an older one, but not a kill found later on a
    subset over mutmut's survival of the same source).  Returns how many."""
    names = kept(seed).read_text().split()
    v, fh, snap = verdicts(), _function_hashes(), _read_snapshot(seed)
    for name in names:
        if v.get(name, "not checked") in ("not checked", "gone"):
            continue
        old, h = snap.get(name), fh.get(_function(name))
        if (old and old.get("judged_on") == "subset" and old["verdict"] == "killed" and old["function_hash"] == h
                and v[name] in ("survived", "no tests")):
            continue        # a later kill on a subset (tests added since) stands over mutmut's older survival
        snap[name] = {"verdict": v[name], "function_hash": h}
    _write_snapshot(seed, snap)
    return len(snap)


def sample(n: int, seed: int) -> dict:
    """{name: verdict} of seed's sample: the names kept in :func:`kept` when it exists (a later draw
    would move as soon as an edited function gains or loses a mutant), else a new draw of n.  A kept
    name whose function now has fewer mutants is "gone".

    mutmut forgets the verdicts of every function an edited test file reaches (an edited test could
    have been weakened).  Where it has, a name's kept verdict (:func:`snapshot`) stands in, but only
    while its function's source is the one it was judged on (the same hash); so does a kill found
    later on a subset of the tests (``mutation_subset.py``, with tests added since) over a survival;
    without a ``mutants/`` folder the kept verdicts are the report."""
    v, fh, snap = verdicts(), _function_hashes(), _read_snapshot(seed)
    path = kept(seed)
    names = path.read_text().split() if path.exists() else draw(n, seed)
    out = {}
    for name in names:
        cur = v.get(name, "gone") if v else "not checked"
        old = snap.get(name)
        same_source = old and (not v or (old["function_hash"] and old["function_hash"] == fh.get(_function(name))))
        later_kill = old and old.get("judged_on") == "subset" and old["verdict"] == "killed"
        if same_source and (cur == "not checked" or (later_kill and cur in ("survived", "no tests"))):
            cur = old["verdict"]
        out[name] = cur
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=700)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--report", action="store_true", help="the sample's verdicts instead of names to run")
    ap.add_argument("--draw", action="store_true", help="draw the sample anew and keep its names (bench/)")
    ap.add_argument("--snapshot", action="store_true",
                    help="keep the sample's decided verdicts (bench/), before a run that edited tests reset them")
    args = ap.parse_args()
    if args.draw:
        kept(args.seed).write_text("\n".join(draw(args.n, args.seed)) + "\n")
    if args.snapshot:
        print(f"{snapshot(args.seed)} verdicts kept in {_snapshot_path(args.seed)}")
        return
    s = sample(args.n, args.seed)
    if not args.report:
        print("\n".join(name for name, verdict in s.items() if verdict == "not checked"))
        return
    c = Counter(s.values())
    print(f"sample of {len(s)} (seed {args.seed}): " + ", ".join(f"{k} {c[k]}" for k in sorted(c)))
    for label, den in (("reached by a selected test", c["killed"] + c["survived"]),
                       ("all sampled (no tests counts as survived)", c["killed"] + c["survived"] + c["no tests"])):
        if den:
            p = c["killed"] / den
            half = 1.96 * math.sqrt(p * (1 - p) / den)
            print(f"score over {label}: {c['killed']} / {den} = {100 * p:.1f} % +- {100 * half:.1f} %")
    packages = sorted({name.split(".")[0] for name in s})
    for pkg in packages:
        cp = Counter(v for name, v in s.items() if name.split(".")[0] == pkg)
        den = cp["killed"] + cp["survived"]
        print(f"  {pkg}: killed {cp['killed']}, survived {cp['survived']}, no tests {cp['no tests']}"
              + (f", {100 * cp['killed'] / den:.1f} % of reached" if den else ""))
    print("survivors:")
    for name, verdict in s.items():
        if verdict == "survived":
            print("  " + name)


if __name__ == "__main__":
    main()
