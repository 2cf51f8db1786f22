"""``latstab sweep-report``: summary tables and plots of a sweep's Parquet rows."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from .sweep import TIMING_PREFIX, read_results
from .tables import format_frame

METRICS = ("max_abs_e_y", "rms_e_y", "max_abs_alpha", "max_abs_RI", "max_abs_yaw_error")


def swept_keys(df: pd.DataFrame) -> list[str]:
    """Parameter columns that take more than one value."""
    keys = [c for c in df.columns if c.split(".")[0] in ("run", "controller", "model_error") or c == "controller"]
    return [k for k in keys if df[k].nunique(dropna=False) > 1]


def summarize(df: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Per swept parameter: run count, success and margin rates, worst and mean metrics."""
    ok = df[df.status == "ok"]
    tables = {}
    for key in swept_keys(df):
        g = ok.groupby(key)
        t = pd.DataFrame({"runs": df.groupby(key).size(), "ok": g.size()})
        if "within_margins" in ok:
            t["within_margins_%"] = 100 * g.within_margins.mean()
        for m in METRICS:
            if m in ok:
                t[f"max {m}"] = g[m].max()
        tables[key] = t.fillna(0)
    return tables


def plot(df: pd.DataFrame, out_dir: Path) -> list[Path]:
    """Lateral error against the first swept key (one line per second key), and a success map."""
    from .plotting import pyplot, save
    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = [k for k in swept_keys(df) if pd.api.types.is_numeric_dtype(df[k])]
    ok = df[df.status == "ok"]
    paths = []
    if not keys or ok.empty:
        return paths
    x = "run.speed" if "run.speed" in keys else keys[0]
    hue = next((k for k in keys if k != x), None)
    fig, ax = plt.subplots(figsize=(7, 4))
    for val, grp in ok.groupby(hue) if hue else [(None, ok)]:
        s = grp.groupby(x).max_abs_e_y.max() if "max_abs_e_y" in grp else grp.groupby(x).max_abs_yaw_error.max()
        ax.plot(s.index, s.values, "o-", label=f"{hue} = {val:g}" if hue else None)
    ax.set(xlabel=x, ylabel="worst max |e_y| [m]" if "max_abs_e_y" in ok else "worst yaw error [rad/s]",
           title="lateral error against " + x)
    if hue:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(save(fig, out_dir / "error_vs_parameter.png"))
    if hue and "within_margins" in ok:
        piv = ok.pivot_table(index=hue, columns=x, values="within_margins", aggfunc="mean")
        fig, ax = plt.subplots(figsize=(7, 4))
        im = ax.imshow(piv.to_numpy(dtype=float), vmin=0, vmax=1, cmap="RdYlGn", aspect="auto", origin="lower")
        ax.set_xticks(range(len(piv.columns)), [f"{v:g}" for v in piv.columns])
        ax.set_yticks(range(len(piv.index)), [f"{v:g}" for v in piv.index])
        ax.set(xlabel=x, ylabel=hue, title="share of runs within margins (no rear-slip/RI violation, |alpha| <= 0.1)")
        fig.colorbar(im, ax=ax)
        paths.append(save(fig, out_dir / "success_map.png"))
    return paths


def run(args) -> int:
    df = read_results(args.results)
    n_err = int((df.status != "ok").sum())
    print(f"{args.results}: {len(df)} runs, {len(df) - n_err} ok, {n_err} errors")
    if n_err:
        print(format_frame(df[df.status != "ok"][["run_id", "error"]].head(10).set_index("run_id"),
                           "first errors"))
    for key, table in summarize(df).items():
        print(format_frame(table, f"\nby {key}", 4))
    timing = [c for c in df.columns if c.startswith(TIMING_PREFIX)]
    if timing:
        print(format_frame(df[timing].describe().loc[["50%", "max"]], "\ntiming", 4))
    from .cli_values import output_dir
    paths = plot(df, output_dir(args.out_dir, "--out-dir"))
    if paths:
        print("wrote " + ", ".join(str(p) for p in paths))
    return 0
