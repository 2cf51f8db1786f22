"""The NMPC by direct collocation, measured: every figure of README's "NMPC" table and BENCHMARKS.md's NMPC
section comes from this script.

1. ``scenarios``: every shipped scenario in closed loop with the NMPC: build time, statuses, Ipopt
   iterations, solve time p50/p99/max (Ipopt's wall time per step) and the plan defect per step (p50, max).
2. ``starts``: what each start buys on the EV at its limit and the Dallara overtake: at steps of the
   NMPC's own closed loop, the same problem solved from every state held at x0 (cold), from the realtime
   plan simulated on the model (guess), and from the previous solution shifted a sample (states shifted,
   or the shifted inputs solved forward from x0), primal-dual.
3. ``transcriptions``: the first move and the objective of the default collocation, of the RK4 NMPC
   (enough substeps; for the Dallara also 8) and of the collocation with two points more per element (the
   converged answer each is measured against: the discretization error), at steps of the NMPC's closed
   loop on the EV at its limit and the Dallara overtake, with each transcription's build and solve times.
4. ``compare``: ``latstab compare ev_torque_vectoring_limit`` (all four controllers) timed as a user runs it.

    python bench/bench_nmpc.py [scenarios[=NAME,...]] [starts] [transcriptions] [compare]

(``scenarios=oval_55,...``: those scenarios again, their rows replacing theirs in bench/results/nmpc_scenarios.csv.)
"""
import dataclasses
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from vehicle.plant import plant_states
from vehicle.scenarios import load_scenario, shipped_scenarios

from comparison.closed_loop import run_closed_loop
from comparison.controllers import NMPCController
from reference.nmpc import NMPC

OUT = Path(__file__).parent / "results"
pd.set_option("display.width", 250)
pd.set_option("display.max_columns", 30)


def _markdown(df: pd.DataFrame) -> str:
    """A pipe table (numbers to 3 significant digits), as BENCHMARKS.md and README hold them."""
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return "" if np.isnan(v) else f"{v:.3g}"
        return str(v)
    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def _machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def scenarios(names=None):
    rows = []
    for name in names or shipped_scenarios():
        sc = load_scenario(name)
        note = ""
        if sc.settings.offset_free:        # the NMPC's model is the plant's own: it refuses offset-free
            sc = dataclasses.replace(sc, settings=dataclasses.replace(sc.settings, offset_free=False))
            note = "offset-free off"
        t0 = time.perf_counter()
        ctrl = NMPCController(sc.vehicle, sc.settings, bank=sc.bank, speed=sc.speed)
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        df = run_closed_loop(sc, ctrl)
        wall = time.perf_counter() - t0
        st, d = df.solve_time * 1e3, df.plan_defect
        nm = ctrl.solver
        grids = df.plan_grid.value_counts()
        rows.append({"scenario": name, "grid": f"{nm.grid} (first {nm.first_elements})",
                     "refined": int(len(df) - grids.get(nm.grid, 0)),
                     "refined to": ", ".join(f"{g}: {c}" for g, c in grids.items() if g != nm.grid),
                     "steps": len(df), "build s": build, "loop s": wall,
                     "optimal": int((df.status == "optimal").sum()), "not optimal": int((df.status != "optimal").sum()),
                     "iter p50": df.iterations.median(), "iter max": int(df.iterations.max()),
                     "solve p50 ms": st.median(), "solve p99 ms": st.quantile(0.99), "solve max ms": st.max(),
                     "step p50 ms": df.step_time.median() * 1e3, "step max ms": df.step_time.max() * 1e3,
                     "defect p50": d.median(), "defect max": d.max(), "note": note})
        print(pd.DataFrame(rows[-1:]).to_string(index=False, float_format=lambda v: f"{v:.3g}"), flush=True)
    out = pd.DataFrame(rows)
    OUT.mkdir(exist_ok=True)
    path = OUT / "nmpc_scenarios.csv"
    if names and path.exists():         # some scenarios again: their rows replace the recorded ones
        old = pd.read_csv(path)
        out = pd.concat([old[~old.scenario.isin(out.scenario)], out]).sort_values("scenario", kind="stable")
    out.to_csv(path, index=False)
    print(f"\n{_machine()}\n")
    print(_markdown(out))
    return out


class _Recording:
    """The NMPC controller, keeping each step's problem, measured state and reference line."""

    name = "nmpc"

    def __init__(self, sc):
        self.inner = NMPCController(sc.vehicle, sc.settings, bank=sc.bank, speed=sc.speed)
        self.record = []

    def step(self, x, W0, x_ref, **ref):
        out = self.inner.step(x, W0, x_ref, **ref)
        self.record.append((out.problem, np.array(x, float), {"y_ref": ref.get("y_ref", 0.0),
                                                              "psi_ref": ref.get("psi_ref", 0.0)}))
        return out


def _problems(name: str, steps):
    """(problem, measured state, line offsets) at every step up to the last asked, of the NMPC's own closed loop."""
    sc = load_scenario(name)
    rec = _Recording(sc)
    run_closed_loop(sc, rec, steps=max(steps) + 1)
    return sc, rec.record


def _steps(sc, steps):
    return [k for k in steps if k < sc.steps - 1]


def starts(names=("ev_torque_vectoring_limit", "dallara_overtake_nominal"), steps=(1, 25, 75, 150, 225)):
    from realtime import solve_problem
    rows = []
    for name in names:
        ks = _steps(load_scenario(name), steps)
        sc, record = _problems(name, ks)
        for k in ks:
            prob, x, ref = record[k]
            plain = dataclasses.replace(sc.settings, nmpc_defect_tol=0.0)     # one grid: the start's effect alone
            for label in ("cold", "guess", "shifted (states shifted)", "shifted (resimulated)"):
                shifted = label.startswith("shifted")
                nm = NMPC(sc.vehicle, plain, bank=sc.bank, speed=sc.speed, warm_start=shifted)
                guess = None
                if shifted:       # the previous step's solve gives the plan that is shifted
                    nm.start = "resimulate" if "resim" in label else "shift"
                    p0, x0, r0 = record[k - 1]
                    if not nm.solve(p0, x0, **r0).ok:
                        continue
                elif label == "guess":
                    qp = solve_problem(prob)
                    guess = qp.u if qp.status == "optimal" else None
                t0 = time.perf_counter()
                sol = nm.solve(prob, x, guess=guess, **ref)
                wall = time.perf_counter() - t0
                rows.append({"scenario": name, "step": k, "start": label, "status": sol.status,
                             "iterations": sol.iterations, "solve ms": sol.solve_time * 1e3, "call ms": wall * 1e3})
    out = pd.DataFrame(rows)
    OUT.mkdir(exist_ok=True)
    out.to_csv(OUT / "nmpc_starts.csv", index=False)
    summary = out.groupby(["scenario", "start"], sort=False).agg(
        steps=("step", "count"), optimal=("status", lambda v: int((v == "optimal").sum())),
        iterations_mean=("iterations", "mean"), solve_ms_median=("solve ms", "median"),
        solve_ms_max=("solve ms", "max")).reset_index()
    print(f"\n{_machine()}\n")
    print(_markdown(summary))
    return out


def transcriptions(names=("ev_torque_vectoring_limit", "dallara_overtake_nominal"), steps=(0, 25, 75, 150, 225)):
    rows = []
    for name in names:
        ks = _steps(load_scenario(name), steps)
        sc, record = _problems(name, ks)
        s = dataclasses.replace(sc.settings, nmpc_defect_tol=0.0)       # each transcription on its own grid
        default = NMPC(sc.vehicle, s, bank=sc.bank, speed=sc.speed)
        fine = dataclasses.replace(s, nmpc_elements=default.elements, nmpc_order=default.order + 2)
        ev = sc.vehicle.model == "general_ev"
        variants = {"collocation": dict(settings=s), "collocation, 2 points more": dict(settings=fine),
                    "rk4 (default substeps)": dict(settings=s, transcription="rk4")}
        if not ev:      # the NMPC before collocation: RK4 with 2 substeps per sample
            variants["rk4, 8 substeps"] = dict(settings=s, substeps=8)
        built = {}
        for label, kw in variants.items():
            t0 = time.perf_counter()
            built[label] = NMPC(sc.vehicle, kw["settings"], bank=sc.bank, speed=sc.speed, warm_start=False,
                                substeps=kw.get("substeps"), transcription=kw.get("transcription"))
            built[label].build_seconds = time.perf_counter() - t0
        for k in ks:
            prob, x, ref = record[k]
            sols = {label: nm.solve(prob, x, **ref) for label, nm in built.items()}
            # the finest grid as the converged answer: each row's difference is its discretization error
            best = sols["collocation, 2 points more"]
            span = np.maximum(prob.u_ub - prob.u_lb, 1e-12)
            for label, sol in sols.items():
                rows.append({"scenario": name, "step": k, "NMPC": label, "grid": built[label].grid,
                             "status": sol.status, "iterations": sol.iterations, "solve ms": sol.solve_time * 1e3,
                             "build s": built[label].build_seconds, "defect": sol.defect,
                             "first move vs finest / input range": float(np.abs(sol.u[0] - best.u[0]).max() / span.max()),
                             "objective vs finest, rel.": abs(sol.cost - best.cost) / max(abs(best.cost), 1e-12)})
    out = pd.DataFrame(rows)
    OUT.mkdir(exist_ok=True)
    out.to_csv(OUT / "nmpc_transcriptions.csv", index=False)
    summary = out.groupby(["scenario", "NMPC"], sort=False).agg(
        grid=("grid", "first"), build_s=("build s", "first"), steps=("step", "count"),
        optimal=("status", lambda v: int((v == "optimal").sum())),
        iterations_mean=("iterations", "mean"), solve_ms_median=("solve ms", "median"), defect_max=("defect", "max"),
        first_move_vs_finest_max=("first move vs finest / input range", "max"),
        objective_vs_finest_max=("objective vs finest, rel.", "max")).reset_index()
    print(f"\n{_machine()}\n")
    print(_markdown(summary))
    return out


def compare():
    import shutil
    exe = shutil.which("latstab") or str(Path(sys.executable).with_name("latstab"))   # the venv's, unactivated
    cmd = [exe, "compare", "ev_torque_vectoring_limit", "--controllers", "realtime", "realtime-trajectory",
           "cftoc", "nmpc", "--out-dir"]
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:        # the plots are not kept; the printed table is
        t0 = time.perf_counter()
        proc = subprocess.run(cmd + [tmp], capture_output=True, text=True)
        wall = time.perf_counter() - t0
    text = proc.stdout[-4000:] + (proc.stderr[-4000:] if proc.returncode else "")
    text += f"\n`latstab {' '.join(cmd[1:-1])}`: {wall:.1f} s wall, exit {proc.returncode} ({_machine()})\n"
    print(text)
    OUT.mkdir(exist_ok=True)
    (OUT / "nmpc_compare.txt").write_text(text)


if __name__ == "__main__":
    parts = sys.argv[1:] or ["scenarios", "starts", "transcriptions", "compare"]
    for part in parts:
        name, _, arg = part.partition("=")
        fn = {"scenarios": scenarios, "starts": starts, "transcriptions": transcriptions, "compare": compare}[name]
        fn(arg.split(",")) if arg else fn()
