"""``latstab compare``: realtime vs reference controllers in closed loop on one scenario.

Each controller drives the nonlinear plant through the same scenario.  The
table has, per controller, the tracking, slip, RI and constraint figures on
the plant, the closed-loop cost and its ratio to the NMPC's, and the solve
times.  Beside it, the open-loop agreement of the realtime QP with the CFTOC
on a sample of the realtime run's problems.  Plots overlay the controllers in
the paper's figures: the Dallara trajectories, slip angles and tire loads,
or the EV's yaw rate against r_d and its wheel speeds.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from vehicle.geometry import WHEELS
from vehicle.scenarios import load_scenario

from .closed_loop import end_line, run_closed_loop, write_error_log
from .crosscheck import crosscheck
from .metrics import closed_loop_cost, driven_xy, trajectory_metrics
from .plotting import pyplot, save
from .stability import preflight
from .tables import check_outputs, file_label, format_frame, write_csv


def compare_controllers(scenario, controllers=("realtime", "cftoc", "nmpc"), steps=None, agreement_every=5,
                        progress=None, plant=None, call_timeout=None):
    """Closed loops of several controllers on one plant (default the scenario's); returns
    (metrics table, {name: trajectory}, agreement frame)."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    trajs, rows = {}, []
    n = steps or sc.steps
    checks = {}
    for ctrl in controllers:        # a loop that is unstable about its steady state is named before the runs
        check = preflight(sc, ctrl)
        if check is not None:
            checks[ctrl] = check[0]
            print(check[1], flush=True)
    for i, ctrl in enumerate(controllers):
        df = run_closed_loop(sc, ctrl, steps=n,
                             progress=(lambda d, t, l, i=i: progress(i * n + d, len(controllers) * n, l))
                             if progress else None, plant=plant, call_timeout=call_timeout)
        trajs[ctrl] = df
        m = trajectory_metrics(df, sc)
        m["closed_loop_cost"] = closed_loop_cost(df, sc) if not df.empty else float("nan")
        st = df.solve_time.iloc[1:] if len(df) > 1 else df.get("solve_time", pd.Series(dtype=float))
        m.update({"solve_p50_ms": st.median() * 1e3, "solve_p99_ms": st.quantile(0.99) * 1e3,
                  "solve_max_ms": st.max() * 1e3})
        if ctrl in checks:
            m["spectral_radius"] = checks[ctrl]
        rows.append({"controller": ctrl, **m})
    table = pd.DataFrame(rows).set_index("controller")
    if "nmpc" in table.index:
        table["cost_ratio_vs_nmpc"] = table.closed_loop_cost / table.closed_loop_cost["nmpc"]
    agreement = None
    if agreement_every:
        agreement, _ = crosscheck(sc, steps=n, every=agreement_every, plant=plant)
    return table, trajs, agreement


PLOT_FILES = ("trajectories.png", "slip_angles.png", "tire_loads.png", "yaw_rate_wheel_speeds.png", "solve_times.png")


def plot_comparison(sc, trajs: dict, out_dir: Path) -> list[Path]:
    """The paper's figures with one line per controller, and a solve-time histogram."""
    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    if sc.vehicle.model == "vhs":
        fig, ax = plt.subplots(figsize=(8, 3.5))
        track = sc.reference.get("track")
        if track is not None:                       # the reference line, over the stretch driven
            s_end = max(float(np.nanmax(df.s)) if "s" in df and df.s.notna().any() else 0.0
                        for df in trajs.values())
            s_end = s_end or max(float(df.x.max()) for df in trajs.values())
            poses = np.array([track.pose(si) for si in np.linspace(0.0, s_end, 400)])
            ax.plot(poses[:, 0], poses[:, 1], "k--", lw=0.8, label="reference line")
        for name, df in trajs.items():
            ax.plot(*driven_xy(df), label=name)
        for cx, cy in sc.reference.get("checkpoints", ()):
            ax.plot(cx, cy, "k*", ms=10)
        what = "stars: checkpoints" if "checkpoints" in sc.reference else "oval centre line"
        ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{sc.name}: trajectories ({what})")
        ax.legend()
        ax.grid(alpha=0.3)
        paths.append(save(fig, out_dir / "trajectories.png"))
        for quantity, label, fname in (("alpha", "slip angle [rad]", "slip_angles.png"),
                                       ("F_z", "tire load [N]", "tire_loads.png")):
            fig, axes = plt.subplots(len(trajs), 1, figsize=(8, 2.6 * len(trajs)), sharex=True, squeeze=False)
            for ax, (name, df) in zip(axes[:, 0], trajs.items()):
                for w in WHEELS:
                    ax.plot(df.index, df[f"{quantity}_{w}"], label=w)
                if quantity == "alpha":
                    ax.axhline(0.1, color="k", ls=":", lw=0.8)
                    ax.axhline(-0.1, color="k", ls=":", lw=0.8)
                ax.set(ylabel=label, title=name)
                ax.legend(fontsize=7, ncol=4)
                ax.grid(alpha=0.3)
            axes[-1, 0].set_xlabel("time [s]")
            paths.append(save(fig, out_dir / fname))
    else:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for name, df in trajs.items():
            axes[0].plot(df.index, df.r, label=f"r, {name}")
        first = next(iter(trajs.values()))
        axes[0].plot(first.index, first.r_d, "k--", label="r_d")
        axes[0].set(ylabel="yaw rate [rad/s]", title=f"{sc.name}: yaw rate against desired")
        axes[0].legend(fontsize=8)
        for name, df in trajs.items():
            for w in WHEELS:
                axes[1].plot(df.index, df[f"omega_{w}"], label=f"{w} {name}")
        axes[1].set(xlabel="time [s]", ylabel="wheel speed [rad/s]")
        axes[1].legend(fontsize=6, ncol=4)
        for a in axes:
            a.grid(alpha=0.3)
        paths.append(save(fig, out_dir / "yaw_rate_wheel_speeds.png"))
    all_t = np.concatenate([df.solve_time.iloc[1:].to_numpy(dtype=float) for df in trajs.values()])
    all_t = all_t[np.isfinite(all_t) & (all_t > 0)]
    if not all_t.size:          # no controller timed its solves (a user's may not)
        return paths
    fig, ax = plt.subplots(figsize=(8, 3.5))
    bins = np.logspace(np.log10(max(all_t.min(), 1e-5)), np.log10(max(all_t.max(), 2e-5)), 40)
    for name, df in trajs.items():
        st = df.solve_time.iloc[1:].to_numpy(dtype=float)
        st = st[np.isfinite(st) & (st > 0)]
        if st.size:
            ax.hist(st, bins=bins, alpha=0.6, label=name)
    ax.set_xscale("log")
    ax.set(xlabel="solve time per step [s]", ylabel="steps", title=f"{sc.name}: solve times")
    ax.legend()
    paths.append(save(fig, out_dir / "solve_times.png"))
    return paths


COLUMNS = ["max_abs_e_y", "rms_e_y", "checkpoint_error_1", "checkpoint_error_2", "rms_yaw_error",
           "max_abs_alpha", "max_abs_RI", "violations_rear_slip", "worst_rear_slip", "violations_yaw_rate",
           "worst_yaw_rate", "violations_RI", "closed_loop_cost", "cost_ratio_vs_nmpc", "solve_p50_ms",
           "solve_p99_ms", "solve_max_ms", "not_optimal", "run_status", "diverged_at_t", "error_at_step"]


def run(args) -> int:
    from .progress import Progress
    from .cli_values import output_dir
    sc = load_scenario(args.scenario)
    out = output_dir(output_dir(args.out_dir, "--out-dir") / sc.name, "--out-dir")
    check_outputs(out, ("metrics.csv", "compare.log", *PLOT_FILES,
                        *(f"trajectory_{file_label(c)}.csv" for c in args.controllers)))
    bar = Progress(f"compare {sc.name}")
    table, trajs, agreement = compare_controllers(sc, tuple(args.controllers), args.steps, args.every,
                                                  progress=bar.update, plant=args.plant,
                                                  call_timeout=args.call_timeout)
    bar.close()
    cols = [c for c in COLUMNS if c in table]
    plant_name = next(iter(trajs.values())).attrs["plant"]
    print(format_frame(table[cols].T, f"{sc.name}: closed loop on the {plant_name} plant", 4))
    if agreement is not None:
        ok = agreement[(agreement.reference_status == "optimal") & (agreement.realtime_status == "optimal")]
        print(f"\nopen-loop agreement, realtime QP vs CFTOC on {len(agreement)} of the realtime run's problems: "
              f"max |du|/range {ok.du_scaled.max():.2e}, max cost gap {ok.cost_gap.max():.2e}")
    ended = [end_line(df) for df in trajs.values() if df.attrs["status"] != "completed"]
    if ended:
        print("\n" + "\n".join(ended))
    write_csv(table, out / "metrics.csv")
    for name, df in trajs.items():
        write_csv(df, out / f"trajectory_{file_label(name)}.csv")
    log = write_error_log(trajs, out / "compare.log")
    drawn = {k: df for k, df in trajs.items() if not df.empty}
    paths = plot_comparison(sc, drawn, out) if drawn else []      # every run ended at its first step: no plot
    print(f"wrote {''.join(f'{p}, ' for p in paths)}metrics.csv and trajectory_*.csv"
          f"{', compare.log (tracebacks)' if log else ''} in {out}")
    return 1 if any(df.attrs["status"] == "error" for df in trajs.values()) else 0
