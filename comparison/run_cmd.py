"""``latstab run``: one controller through one scenario, metrics and plots."""
from __future__ import annotations


import pandas as pd

from vehicle.scenarios import load_scenario

from .closed_loop import run_closed_loop
from .compare import plot_comparison
from .metrics import closed_loop_cost, trajectory_metrics
from .stability import preflight
from .tables import file_label, format_frame, write_csv


def run(args) -> int:
    from .progress import Progress
    from vehicle.plant import plant_states

    from .cli_values import check_noise, output_dir
    sc = load_scenario(args.scenario)
    noise = check_noise(args.noise, plant_states(sc.vehicle))
    out = output_dir(output_dir(args.out_dir, "--out-dir") / sc.name, "--out-dir")
    check = preflight(sc, args.controller)
    if check is not None:
        print(check[1], flush=True)
    bar = Progress(f"run {sc.name}")
    df = run_closed_loop(sc, args.controller, steps=args.steps, noise=noise, seed=args.seed, progress=bar.update,
                         plant=args.plant)
    bar.close()
    label = df.attrs["controller"]
    m = trajectory_metrics(df, sc)
    m["closed_loop_cost"] = closed_loop_cost(df, sc)
    m["solve_p50_ms"] = df.solve_time.median() * 1e3
    m["solve_max_ms"] = df.solve_time.max() * 1e3
    if check is not None:
        m["spectral_radius"] = check[0]
    print(format_frame(pd.Series(m, name=label).to_frame(), f"{sc.name}, {label} on {df.attrs['plant']}", 5))
    if df.attrs["status"] == "diverged":
        print(f"DIVERGED at t = {df.attrs['diverged_at_t']:.2f} s (step {df.attrs['diverged_at_step']}): "
              f"{df.attrs['diverged_reason']}")
    paths = plot_comparison(sc, {label: df}, out)
    path = write_csv(df, out / f"trajectory_{file_label(label)}.csv")
    print(f"wrote {path} and {', '.join(str(p) for p in paths)}")
    return 1 if df.attrs["status"] == "diverged" else 0
