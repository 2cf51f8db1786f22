"""``latstab run``: one controller through one scenario, metrics and plots."""
from __future__ import annotations


import pandas as pd

from vehicle.scenarios import load_scenario

from .closed_loop import end_line, run_closed_loop, write_error_log
from .compare import PLOT_FILES, plot_comparison
from .metrics import closed_loop_cost, trajectory_metrics
from .stability import preflight
from .tables import check_outputs, file_label, format_frame, write_csv


def run(args) -> int:
    from .progress import Progress
    from vehicle.plant import plant_states

    from .cli_values import check_noise, output_dir
    sc = load_scenario(args.scenario)
    noise = check_noise(args.noise, plant_states(sc.vehicle))
    out = output_dir(output_dir(args.out_dir, "--out-dir") / sc.name, "--out-dir")
    check_outputs(out, ("run.log", *PLOT_FILES, f"trajectory_{file_label(args.controller)}.csv"))
    check = preflight(sc, args.controller)
    if check is not None:
        print(check[1], flush=True)
    bar = Progress(f"run {sc.name}")
    df = run_closed_loop(sc, args.controller, steps=args.steps, noise=noise, seed=args.seed, progress=bar.update,
                         plant=args.plant, call_timeout=args.call_timeout)
    bar.close()
    label = df.attrs["controller"]
    if df.empty:                        # the first call failed: the (empty) trajectory and the log
        path = write_csv(df, out / f"trajectory_{file_label(label)}.csv")
        log = write_error_log({label: df}, out / "run.log")
        print(f"{end_line(df)}\nwrote {path} (no steps) and {log} (the traceback)")
        return 1
    m = trajectory_metrics(df, sc)
    m["closed_loop_cost"] = closed_loop_cost(df, sc)
    m["solve_p50_ms"] = df.solve_time.median() * 1e3
    m["solve_max_ms"] = df.solve_time.max() * 1e3
    if check is not None:
        m["spectral_radius"] = check[0]
    print(format_frame(pd.Series(m, name=label).to_frame(), f"{sc.name}, {label} on {df.attrs['plant']}", 5))
    if df.attrs["status"] != "completed":
        print(end_line(df))
    path = write_csv(df, out / f"trajectory_{file_label(label)}.csv")
    log = write_error_log({label: df}, out / "run.log")
    paths = plot_comparison(sc, {label: df}, out)
    print(f"wrote {path}{f', {log} (the traceback)' if log else ''} and {', '.join(str(p) for p in paths)}")
    return 1 if df.attrs["status"] != "completed" else 0
