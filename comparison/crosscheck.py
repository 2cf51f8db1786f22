"""``latstab crosscheck``: the realtime QP against the Pyomo/Ipopt CFTOC on identical problems.

The realtime controller drives the nonlinear plant through a scenario
(trajectory linearization by default, so every step's problem is LTV).  Each
sampled step's :class:`vehicle.problem.MPCProblem` is solved again by the
reference CFTOC, and the two plans are compared: the largest input difference
scaled by each input's bound range, and the relative cost gap.  Tolerances:
1e-5 and 1e-6 (issue 4).  Tables go to stdout, plots to PNG files.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from vehicle.scenarios import load_scenario

from .closed_loop import run_closed_loop
from .controllers import RealtimeController
from .tables import format_frame

DU_TOL = 1e-5
COST_TOL = 1e-6


class RecordingController(RealtimeController):
    """The realtime controller, keeping each step's problem and plan."""

    def __init__(self, params, settings, **options):
        super().__init__(params, settings, **options)
        self.name = f"realtime-{settings.linearization}"
        self.record = []

    def step(self, x, W0, x_ref, **ref):
        out = super().step(x, W0, x_ref, **ref)
        self.record.append(out)
        return out


def compare_step(problem, u_rt: np.ndarray, cost_rt: float, reference) -> dict:
    """Agreement of one realtime plan with the reference solve of the same problem."""
    sol = reference.solve(problem)
    span = np.maximum(problem.u_ub - problem.u_lb, 1e-12)
    du = np.abs(u_rt - sol.u) / span
    gap = abs(cost_rt - sol.cost) / max(abs(sol.cost), 1e-12)
    return {"du_scaled": float(du.max()), "du0_scaled": float(du[0].max()), "cost_gap": gap,
            "cost_realtime": cost_rt, "cost_reference": sol.cost, "reference_status": sol.status,
            "reference_message": sol.message, "reference_iterations": sol.iterations,
            "reference_time": sol.solve_time}


def crosscheck(scenario, steps: int | None = None, every: int = 1, linearization: str = "trajectory",
               realtime_tol: float = 1e-8, progress=None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Closed loop of the realtime MPC, each sampled step re-solved by the CFTOC.

    ``realtime_tol`` is OSQP's eps for this check: it compares formulations,
    so both solvers run tight (at the realtime default 1e-5, polished OSQP
    agrees to ~2e-5 of an input's range on the worst Dallara step).

    Returns
    -------
    (per_step, trajectory)
        ``per_step``: one row per compared step; ``trajectory``: the closed loop.
    """
    from reference.cftoc import CFTOC
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    settings = dataclasses.replace(sc.settings, linearization=linearization)
    ctrl = RecordingController(sc.vehicle, settings, tol=realtime_tol)
    n = steps or sc.steps
    total = n + len(range(0, n, every))
    traj = run_closed_loop(sc.replace(settings=settings), ctrl, steps=n,
                           progress=(lambda d, t, l: progress(d, total, l)) if progress else None)
    ref = CFTOC()
    rows = []
    for i, k in enumerate(range(0, n, every)):
        rec = ctrl.record[k]
        row = {"step": k, "t": k * sc.dt, "realtime_status": rec.status, "realtime_flags": ",".join(rec.flags),
               "realtime_step_time": rec.step_time, "realtime_solve_time": rec.solve_time,
               "time_invariant": bool(rec.problem.info.get("time_invariant"))}
        row.update(compare_step(rec.problem, rec.u_plan, rec.cost, ref))
        rows.append(row)
        if progress:
            progress(n + i + 1, total, f"{sc.name} cftoc")
    per = pd.DataFrame(rows).set_index("step")
    per.attrs.update({"scenario": sc.name, "linearization": linearization, "realtime_tol": realtime_tol})
    return per, traj


def summarize(per: pd.DataFrame) -> pd.DataFrame:
    """One row per scenario: agreement and timing figures with pass/fail."""
    ok = per[(per.reference_status == "optimal") & (per.realtime_status == "optimal")]
    row = {
        "scenario": per.attrs.get("scenario", ""),
        "problems": len(per),
        "LTV": int((~per.time_invariant).sum()),
        "both_optimal": len(ok),
        "max_du_scaled": ok.du_scaled.max() if len(ok) else np.nan,
        "median_du_scaled": ok.du_scaled.median() if len(ok) else np.nan,
        "max_cost_gap": ok.cost_gap.max() if len(ok) else np.nan,
        "realtime_p50_ms": per.realtime_step_time.median() * 1e3,
        "realtime_p99_ms": per.realtime_step_time.quantile(0.99) * 1e3,
        "cftoc_p50_ms": per.reference_time.median() * 1e3,
        "cftoc_p99_ms": per.reference_time.quantile(0.99) * 1e3,
    }
    row["agree"] = bool(len(ok) == len(per) and row["max_du_scaled"] <= DU_TOL and row["max_cost_gap"] <= COST_TOL)
    return pd.DataFrame([row]).set_index("scenario")


def plot(per: pd.DataFrame, traj: pd.DataFrame, out_dir: Path) -> list[Path]:
    """Agreement, timing and trajectory plots as PNG files; returns their paths."""
    from .plotting import pyplot, save
    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    name = per.attrs.get("scenario", "scenario")
    paths = []
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.semilogy(per.t, per.du_scaled.clip(lower=1e-16), ".", label="max |du| / input range")
    ax.semilogy(per.t, per.cost_gap.clip(lower=1e-16), "x", label="relative cost gap")
    ax.axhline(DU_TOL, color="C0", ls="--", lw=0.8, label=f"du tolerance {DU_TOL:g}")
    ax.axhline(COST_TOL, color="C1", ls="--", lw=0.8, label=f"cost tolerance {COST_TOL:g}")
    ax.set(xlabel="time [s]", ylabel="realtime vs reference", title=f"{name}: OSQP QP vs Pyomo/Ipopt CFTOC")
    ax.legend(fontsize=8)
    paths.append(save(fig, out_dir / "agreement.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    bins = np.logspace(np.log10(max(min(per.realtime_step_time.min(), per.reference_time.min()), 1e-5)),
                       np.log10(max(per.realtime_step_time.max(), per.reference_time.max())), 40)
    ax.hist(per.realtime_step_time, bins=bins, alpha=0.7, label="realtime step (linearize+condense+solve)")
    ax.hist(per.reference_time, bins=bins, alpha=0.7, label="CFTOC Ipopt solve")
    ax.set_xscale("log")
    ax.set(xlabel="seconds", ylabel="steps", title=f"{name}: time per step")
    ax.legend(fontsize=8)
    paths.append(save(fig, out_dir / "timing.png"))

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    if "steer_fl" in traj and traj["steer_fl"].abs().max() > 0:
        axes[0].plot(traj.x, traj.y, label="path y(x)")
        axes[0].set(ylabel="y [m]")
        axes[1].plot(traj.x, traj.steer_fl, label="front steer")
        axes[1].set(ylabel="steer [rad]")
        for w in ("fl", "fr", "rl", "rr"):
            axes[2].plot(traj.x, traj[f"alpha_{w}"], label=f"alpha {w}")
        axes[2].set(xlabel="x [m]", ylabel="slip angle [rad]")
    else:
        t = traj.index
        axes[0].plot(t, traj.r, label="r")
        axes[0].plot(t, traj.r_d, "--", label="r_d")
        axes[0].set(ylabel="yaw rate [rad/s]")
        for w in ("fl", "fr", "rl", "rr"):
            axes[1].plot(t, traj[f"omega_{w}"], label=f"omega {w}")
            axes[2].plot(t, traj[f"torque_{w}"], label=f"torque {w}")
        axes[1].set(ylabel="wheel speed [rad/s]")
        axes[2].set(xlabel="time [s]", ylabel="torque [N m]")
    for a in axes:
        a.legend(fontsize=7, loc="best")
        a.grid(alpha=0.3)
    axes[0].set_title(f"{name}: realtime controller on the nonlinear plant")
    paths.append(save(fig, out_dir / "trajectory.png"))
    return paths


def run(args) -> int:
    from .progress import Progress
    summaries = []
    for name in args.scenario:
        bar = Progress(f"crosscheck {name}")
        per, traj = crosscheck(name, args.steps, args.every, args.linearization, args.realtime_tol,
                               progress=bar.update)
        bar.close()
        summaries.append(summarize(per))
        out = Path(args.out_dir) / per.attrs["scenario"]
        paths = plot(per, traj, out)
        per.to_csv(out / "crosscheck.csv")
        traj.to_csv(out / "trajectory.csv")
        worst = per.sort_values("du_scaled", ascending=False).head(3)
        print(format_frame(worst[["t", "du_scaled", "cost_gap", "realtime_status", "reference_status",
                                  "reference_iterations"]], f"\n{name}: the three least-agreeing steps", 3))
        print(f"wrote {', '.join(str(p) for p in paths)} and {out / 'crosscheck.csv'}")
    table = pd.concat(summaries)
    print(format_frame(table, "\nrealtime (condensed QP: exact methods, else OSQP) vs reference (Pyomo CFTOC, Ipopt) "
                              "on identical problems", 3))
    print(f"tolerances: max |du|/range <= {DU_TOL:g}, relative cost gap <= {COST_TOL:g}; "
          f"OSQP eps {args.realtime_tol:g} (polished), Ipopt tol 1e-8")
    bad = table[~table.agree]
    if len(bad):
        print(f"DISAGREEMENT in {list(bad.index)}")
        return 1
    print("all scenarios agree")
    return 0
