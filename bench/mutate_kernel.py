"""Hand-made mutants of the C kernel (``realtime/kernel.c``), each compiled and judged by the kernel's
unit tests; mutmut mutates Python only.

For each mutant: copy the packages to a temporary checkout, apply the one-line change to its
kernel.c, point a fresh compile cache at it, and run the kernel's tests there.  A mutant is killed
when a test fails (a mutant that does not compile counts as killed by the compiler and is reported
so).  Prints one line per mutant and the score; exit 1 when one survives.

    python bench/mutate_kernel.py [-k NAME]
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ["tests/realtime/test_stage_kernel.py", "tests/realtime/test_condense_qp.py",
         "tests/realtime/test_dual_active_set.py", "tests/realtime/test_controller.py",
         "tests/realtime/test_riccati_phase.py", "tests/realtime/test_fused.py"]

#: (name, the line as it is, the mutant)
MUTANTS = [
    ("pre-stabilized A - B K: sign", "for (int k = 0; k < m; ++k) acc -= AT(B, m, i, k) * AT(K, n, k, j);",
     "for (int k = 0; k < m; ++k) acc += AT(B, m, i, k) * AT(K, n, k, j);"),
    ("free input response -K x: sign lost", "for (int i = 0; i < m; ++i) tk[i] = -tk[i];",
     "for (int i = 0; i < m; ++i) tk[i] = tk[i];"),
    ("state-row lower bound: free response dropped", "hlo[(size_t)k * c + i] = hlb[i] - He[(size_t)k * n + i];",
     "hlo[(size_t)k * c + i] = hlb[i];"),
    ("gradient factor 2", "for (int i = 0; i < m; ++i) g[i] *= 2.0;", "for (int i = 0; i < m; ++i) g[i] *= 1.0;"),
    ("Hessian: terminal block dropped", "double v = 2.0 * (accQ[p * m + q] + accR[p * m + q] + blk[p * m + q]);",
     "double v = 2.0 * (accQ[p * m + q] + accR[p * m + q]);"),
    ("Dugoff saturation test", "int sat = lam >= 1;", "int sat = lam >= 2;"),
    ("Dugoff below saturation", "double f = sat ? 1.0 : lam * (2 - lam);", "double f = sat ? 1.0 : lam;"),
    ("slip angle: yaw term sign", "return delta - atan((vy + dp[ST_A + i] * r) / (u - dp[ST_S + i] * r));",
     "return delta - atan((vy - dp[ST_A + i] * r) / (u - dp[ST_S + i] * r));"),
    ("Pacejka curvature term", "double phi = bs - E * (bs - atan(bs));", "double phi = bs + E * (bs - atan(bs));"),
    ("dual KKT check: stationarity tolerance loosened", "return (!(stat <= 1e-8) || !(viol <= 10.0)) ? 6 : 0;",
     "return (!(stat <= 1e+8) || !(viol <= 10.0)) ? 6 : 0;"),
    ("dual KKT check: wrong-signed multipliers accepted",
     "if (yup[j] < 0 || ylo[j] > 0 || ys[j] > 0) viol = fmax(viol, 1e3);", "if (0) viol = fmax(viol, 1e3);"),
    ("rollout: input term sign", "for (int j = 0; j < m; ++j) acc += Bk[(size_t)i * m + j] * uk[j];\n            xn[i] = acc;",
     "for (int j = 0; j < m; ++j) acc -= Bk[(size_t)i * m + j] * uk[j];\n            xn[i] = acc;"),
    ("Riccati: stage weight Q dropped", "Sn[i * n + j] += acc + Q[i * n + j];", "Sn[i * n + j] += acc;"),
    ("Riccati: reference term sign", "double acc = qn[i] - t[i];", "double acc = qn[i] + t[i];"),
    ("Riccati: affine term dropped from the gain's right side", "for (int i = 0; i < n; ++i) t[i] += q[i];\n        for (int i = 0; i < m; ++i) {",
     "for (int i = 0; i < n; ++i) t[i] = q[i];\n        for (int i = 0; i < m; ++i) {"),
    ("Riccati: a state row's upper bound not checked", "if (h > hub[r] || h < hlb[r]) feasible = 0;",
     "if (h < hlb[r]) feasible = 0;"),
    ("dual: a row's product shared with the next row's", "if (bi != last) {", "if (last == NULL) {"),
    ("dual: the slack's coefficient left out of a state row",
     "if (C->slack[i] >= 0) si += x[C->slack[i]];", "if (0) si += x[C->slack[i]];"),
    ("dual: a row shortened by one entry", "while (l > 0 && HSu[(size_t)j * nu + l - 1] == 0.0) --l;",
     "while (l > 0 && HSu[(size_t)j * nu + l - 1] == 0.0) --l;\n        if (l > 0) --l;"),
    ("one call: the friction circle's lower side", "lo[i] = fmax(lo[i], -cap[8 + w] - q0);",
     "lo[i] = fmax(lo[i], cap[8 + w] - q0);"),
    ("one call: the braking cap read as the driving one", "lo[i] = fmax(lo[i], -cap[4 + w] - q0);",
     "lo[i] = fmax(lo[i], -cap[w] - q0);"),
    ("one call: the affine term's bank part", "aff[(size_t)k * n + i] = EW[i] + Dd[i] + Cdp[i] * bank + kappa[k] * Cdk[i];",
     "aff[(size_t)k * n + i] = EW[i] + Dd[i] + kappa[k] * Cdk[i];"),
    ("one call: the model state's psi_ref", "x0[i] = xp[sidx[i]] * ssign[i] - (my[i] * xp[np_] + mpsi[i] * xp[np_ + 1]);",
     "x0[i] = xp[sidx[i]] * ssign[i] - (my[i] * xp[np_]);"),
    ("one call: the bank's input check", "if (!(fabs(bank) < 0.8) ||", "if (!(fabs(bank) < 8.0) ||"),
    ("one call: the full QP not tried after an infeasible slack-free one",
     "if (rc == 0 || soft || (rc != 1 && rc != 5)) break;", "if (rc == 0 || soft || (rc != 5)) break;"),
]


def run_one(name, before, after, python):
    source = (ROOT / "realtime" / "kernel.c").read_text()
    if source.count(before) != 1:
        return "stale (the line is not in kernel.c exactly once)"
    with tempfile.TemporaryDirectory(prefix="latstab-kmut-") as tmp:
        tmp = Path(tmp)
        for part in ("vehicle", "realtime", "reference", "comparison", "tests", "data"):
            shutil.copytree(ROOT / part, tmp / part, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy(ROOT / "pyproject.toml", tmp / "pyproject.toml")
        (tmp / "realtime" / "kernel.c").write_text(source.replace(before, after))
        env = dict(os.environ, PYTHONPATH=str(tmp), LATSTAB_CACHE_DIR=str(tmp / "cache"),
                   OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        check = subprocess.run([python, "-c", "from realtime import kernel; import sys; "
                                              "sys.exit(0 if kernel.available() else 3)"],
                               cwd=tmp, env=env, capture_output=True, text=True)
        if check.returncode == 3:
            return "killed (does not compile)"
        proc = subprocess.run([python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *TESTS],
                              cwd=tmp, env=env, capture_output=True, text=True)
        return "killed" if proc.returncode else "SURVIVED"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only mutants whose name contains this")
    args = ap.parse_args()
    results = []
    for name, before, after in MUTANTS:
        if args.k and args.k not in name:
            continue
        verdict = run_one(name, before, after, sys.executable)
        results.append(verdict)
        print(f"{verdict:40s} {name}", flush=True)
    killed = sum(v.startswith("killed") for v in results)
    print(f"\n{killed} of {len(results)} kernel mutants killed")
    return 0 if killed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
