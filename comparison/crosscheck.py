"""``latstab crosscheck``: the realtime QP against the Pyomo/Ipopt CFTOC on identical problems.

The realtime controller drives the nonlinear plant through a scenario
(trajectory linearization by default, so every step's problem is LTV).  Each
sampled step's :class:`vehicle.problem.MPCProblem` is solved again by the
reference CFTOC, and the two plans are compared: the largest input difference
scaled by each input's bound range, and the cost gap (relative, and absolute below a cost of
1: a plan on its reference costs about 0, Ipopt's about 1e-9).  Tolerances:
1e-5 and 1e-6 (issue 4).  Tables go to stdout, plots to PNG files.

Any other controller (``controller=``, CLI ``--controller``, a user's ``module:attr``
among them) is checked by its first move: where its :class:`ControlStep` exposes the
problem it solved (``problem``, an :class:`vehicle.problem.MPCProblem`, and ``u_plan``),
that problem is solved by the CFTOC and the first decisions compared; steps without a
problem are listed as ``not exposed``.  Any plant of the interface may be driven.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from vehicle.problem import MPCProblem
from vehicle.scenarios import load_scenario

from .closed_loop import end_line, run_closed_loop, write_error_log
from .controllers import RealtimeController
from .tables import check_outputs, format_frame, write_csv

DU_TOL = 1e-5
COST_TOL = 1e-6


class Recorder:
    """Any controller, keeping each step's ControlStep (its return checked and converted as the closed
    loop's boundary does, :func:`comparison.boundary.control_step`: a wrong return is the controller's
    error at that step, named so)."""

    def __init__(self, inner, params):
        from .boundary import control_step
        self.inner, self.name, self.record = inner, getattr(inner, "name", "controller"), []
        self._check = control_step(params)

    def step(self, x, W0, x_ref, **ref):
        from .boundary import CallFailed, _describe
        raw = self.inner.step(x, W0, x_ref, **ref)
        try:
            out = self._check(raw)
        except (TypeError, ValueError) as exc:      # worded as the closed loop's boundary words it
            raise CallFailed(f"controller {self.name!r}", "step", f"returned {_describe(raw)}: {exc}") from None
        self.record.append(out)
        return out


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


def compare_step(problem, u_rt: np.ndarray, cost_rt: float, reference, first_move: bool = False) -> dict:
    """Agreement of one plan (``first_move``: its first decisions only) with the reference solve of
    the same problem."""
    why = _not_comparable(problem, u_rt)
    if why:
        return {"du_scaled": np.nan, "du0_scaled": np.nan, "cost_gap": np.nan, "cost_realtime": cost_rt,
                "cost_reference": np.nan, "reference_status": "not exposed",
                "reference_message": why, "reference_iterations": 0, "reference_time": np.nan}
    sol = reference.solve(problem)
    span = np.maximum(problem.u_ub - problem.u_lb, 1e-12)
    u_rt = np.asarray(u_rt, float).reshape(-1, problem.m)          # (N, m), as the reference's plan
    if first_move:
        du = np.abs(u_rt[:1] - sol.u[:1]) / span
        gap = np.nan
    else:
        du = np.abs(u_rt - sol.u) / span
        # relative, and absolute below a cost of 1: a plan at the reference costs ~0, and Ipopt's
        # interior point stops some 1e-9 above it
        gap = abs(cost_rt - sol.cost) / max(abs(sol.cost), 1.0)
    return {"du_scaled": float(du.max()), "du0_scaled": float(du[0].max()), "cost_gap": gap,
            "cost_realtime": cost_rt, "cost_reference": sol.cost, "reference_status": sol.status,
            "reference_message": sol.message, "reference_iterations": sol.iterations,
            "reference_time": sol.solve_time}


def _time_invariant(problem) -> bool:
    info = getattr(problem, "info", None)
    return bool(info.get("time_invariant")) if isinstance(info, dict) else False


def _not_comparable(problem, u_plan) -> str:
    """Why a step's exposed problem and plan cannot be solved again and compared ("" when they can)."""
    if problem is None or u_plan is None:
        return "the controller's step exposes no problem" if problem is None else \
            "the controller's step exposes a problem but no u_plan"
    if not isinstance(problem, MPCProblem):
        return (f"the controller's step exposes a {type(problem).__name__} as its problem, not a "
                "vehicle.problem.MPCProblem")
    try:
        u = np.asarray(u_plan, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return f"the controller's u_plan is a {type(u_plan).__name__}, not numbers"
    if u.size != problem.N * problem.m or not np.isfinite(u).all():
        return (f"the controller's u_plan has {u.size} values{'' if np.isfinite(u).all() else ', not all finite'}; "
                f"its problem has N m = {problem.N} x {problem.m}")
    return ""


#: the files a crosscheck writes into its scenario's folder
OUTPUT_FILES = ("crosscheck.csv", "trajectory.csv", "crosscheck.log", "agreement.png", "timing.png", "trajectory.png")
#: the columns of a crosscheck's per-step table (also of one with no steps: a run that ended at its first)
PER_STEP_COLUMNS = ("t", "realtime_status", "realtime_flags", "realtime_step_time", "realtime_solve_time",
                    "time_invariant", "du_scaled", "du0_scaled", "cost_gap", "cost_realtime", "cost_reference",
                    "reference_status", "reference_message", "reference_iterations", "reference_time")


def crosscheck(scenario, steps: int | None = None, every: int = 1, linearization: str = "trajectory",
               realtime_tol: float = 1e-8, progress=None, controller=None,
               plant=None, call_timeout: float | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Closed loop of the realtime MPC, each sampled step re-solved by the CFTOC.

    ``realtime_tol`` is OSQP's eps for this check: it compares formulations,
    so both solvers run tight (at the realtime default 1e-5, polished OSQP
    agrees to ~2e-5 of an input's range on the worst Dallara step).
    ``controller`` (a name, ``module:attr`` or object): check that controller's first
    moves instead of the realtime QP's plans; ``plant``: the plant driven.

    Returns
    -------
    (per_step, trajectory)
        ``per_step``: one row per compared step; ``trajectory``: the closed loop.
    """
    from reference.cftoc import CFTOC
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    first_move = controller is not None
    if first_move:
        from .controllers import make_controller
        ctrl = Recorder(make_controller(controller, sc) if isinstance(controller, str) else controller, sc.vehicle)
        if isinstance(controller, str):       # named as given (module:attr), in the tables and the error line
            ctrl.name = controller
    else:
        sc = sc.replace(settings=dataclasses.replace(sc.settings, linearization=linearization))
        ctrl = RecordingController(sc.vehicle, sc.settings, tol=realtime_tol)
    n = steps or sc.steps
    total = n + len(range(0, n, every))
    traj = run_closed_loop(sc, ctrl, steps=n, plant=plant, call_timeout=call_timeout,
                           progress=(lambda d, t, l: progress(d, total, l)) if progress else None)
    n = len(ctrl.record)          # a diverged run ends early
    ref = CFTOC()
    rows = []
    for i, k in enumerate(range(0, n, every)):
        rec = ctrl.record[k]
        row = {"step": k, "t": k * sc.dt, "realtime_status": rec.status, "realtime_flags": ",".join(rec.flags),
               "realtime_step_time": rec.step_time, "realtime_solve_time": rec.solve_time,
               "time_invariant": _time_invariant(rec.problem)}
        row.update(compare_step(rec.problem, rec.u_plan, rec.cost, ref, first_move))
        rows.append(row)
        if progress:
            progress(n + i + 1, total, f"{sc.name} cftoc")
    per = pd.DataFrame(rows, columns=["step", *PER_STEP_COLUMNS]).set_index("step")
    per.attrs.update({"scenario": sc.name, "linearization": linearization, "realtime_tol": realtime_tol,
                      "controller": ctrl.name, "first_move": first_move, "plant": traj.attrs["plant"],
                      "run_status": traj.attrs["status"]})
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
    if per.attrs.get("first_move"):
        row.update(controller=per.attrs["controller"], max_du0_scaled=ok.du0_scaled.max() if len(ok) else np.nan,
                   not_exposed=int((per.reference_status == "not exposed").sum()))
        row["agree"] = bool(len(ok) == len(per) and row["max_du0_scaled"] <= DU_TOL)
    else:
        row["agree"] = bool(len(ok) == len(per) and row["max_du_scaled"] <= DU_TOL and row["max_cost_gap"] <= COST_TOL)
    row["run_status"] = per.attrs.get("run_status", "completed")
    row["agree"] = row["agree"] and row["run_status"] == "completed"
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

    times = {label: col.to_numpy(dtype=float) for label, col in
             ((f"{per.attrs.get('controller', 'realtime')} step", per.realtime_step_time),
              ("CFTOC Ipopt solve", per.reference_time))}
    times = {k: v[np.isfinite(v) & (v > 0)] for k, v in times.items()}
    if all(v.size for v in times.values()):
        fig, ax = plt.subplots(figsize=(8, 4))
        lo = max(min(v.min() for v in times.values()), 1e-5)
        bins = np.logspace(np.log10(lo), np.log10(max(max(v.max() for v in times.values()), 2 * lo)), 40)
        for label, v in times.items():
            ax.hist(v, bins=bins, alpha=0.7, label=label)
        ax.set_xscale("log")
        ax.set(xlabel="seconds", ylabel="steps", title=f"{name}: time per step")
        ax.legend(fontsize=8)
        paths.append(save(fig, out_dir / "timing.png"))

    if traj.empty:                     # the run ended at its first step: no trajectory to draw
        return paths
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    if "omega_fl" not in traj or ("steer_fl" in traj and traj["steer_fl"].abs().max() > 0):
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
    from .cli_values import output_dir
    from .progress import Progress
    summaries = []
    output_dir(args.out_dir, "--out-dir")
    for name in args.scenario:           # every scenario (and the files it writes) checked before the first run
        check_outputs(Path(args.out_dir) / load_scenario(name).name, OUTPUT_FILES)
    for name in args.scenario:
        bar = Progress(f"crosscheck {name}")
        per, traj = crosscheck(name, args.steps, args.every, args.linearization, args.realtime_tol,
                               progress=bar.update, controller=args.controller, plant=args.plant,
                               call_timeout=args.call_timeout)
        bar.close()
        summaries.append(summarize(per))
        out = output_dir(Path(args.out_dir) / per.attrs["scenario"], "--out-dir")
        write_csv(per, out / "crosscheck.csv")
        write_csv(traj, out / "trajectory.csv")
        log = write_error_log({traj.attrs["controller"]: traj}, out / "crosscheck.log")
        paths = plot(per, traj, out)
        if traj.attrs["status"] != "completed":
            print(f"{name}: {end_line(traj)}")
        skipped = per[per.reference_status == "not exposed"]
        if len(skipped):
            print(f"{name}: {len(skipped)} of {len(per)} steps not compared: {skipped.reference_message.iloc[0]}")
        if len(per):
            worst = per.sort_values("du_scaled", ascending=False).head(3)
            print(format_frame(worst[["t", "du_scaled", "cost_gap", "realtime_status", "reference_status",
                                      "reference_iterations"]], f"\n{name}: the three least-agreeing steps", 3))
        print(f"wrote {', '.join(str(p) for p in [*paths, out / 'crosscheck.csv', out / 'trajectory.csv'])}"
              f"{f' and {log} (the traceback)' if log else ''}")
    table = pd.concat(summaries)
    what = (f"{args.controller}'s first move" if args.controller
            else "realtime (condensed QP: exact methods, else OSQP)")
    print(format_frame(table, f"\n{what} vs reference (Pyomo CFTOC, Ipopt) on identical problems", 3))
    print(f"tolerances: max |du|/range <= {DU_TOL:g}, relative cost gap <= {COST_TOL:g}; "
          f"OSQP eps {args.realtime_tol:g} (polished), Ipopt tol 1e-8")
    bad = table[~table.agree]
    failed = [s for s, status in table.run_status.items() if status == "error"]
    if failed:
        print(f"RUN ERROR in {failed} (the line above each names the call; the traceback is in crosscheck.log)")
        return 1
    if args.controller and "not_exposed" in table:
        unexposed = [s for s, row in table.iterrows() if row.problems and row.not_exposed == row.problems]
        if unexposed:
            print(f"NOT COMPARED in {unexposed}: the controller exposed no problem to solve again (see above)")
            return 1
    if len(bad):
        print(f"DISAGREEMENT in {list(bad.index)}")
        return 1
    print("all scenarios agree")
    return 0
