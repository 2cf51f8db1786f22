"""``latstab sweep-report``: what a sweep says, for a few runs or for a hundred thousand.

Model card
----------
Reads a sweep's rows (every ``*.parquet`` in its folder, read as one dataset; the rows already read are
kept in ``_report_cache.parquet`` there, so a report of a large or running sweep reads only the new
ones) and reports:

* **outcomes**, counted apart: ``within margins`` (completed, no rear-slip or RI violation, |alpha|
  <= 0.1 rad, every step optimal), ``outside margins`` (completed otherwise), ``diverged`` and
  ``error``;
* **one table per swept parameter**: a grid's values as they are, a continuous parameter (more than
  ``MAX_LEVELS`` distinct values, as a random design gives) in quantile bins (``--bins``); per row the
  runs, each outcome's count, the share within margins among the runs that finished (completed or
  diverged; an error says nothing of the controller) with its 95 % Wilson interval, and the worst and
  median of the main metrics.  Controller, plant and scenario get theirs when they are swept;
* **where it breaks**: the parameters ranked by how far the share within margins moves over their
  bins; for the two that matter most, a map of that share on their bins (with the counts), and the
  boundary of the margins from a logistic fit of success on both (L2-regularized, so that a sweep
  that separates perfectly still gives a line), p = 0.5 as the second parameter against the first,
  with a 95 % interval from the fit's curvature (Laplace); for the first alone, the bin edge where the
  share first falls below one half;
* **plots**: outcomes scattered over the two parameters, coloured by outcome; the share within
  margins over the first parameter's bins with its intervals; the success map.

``latstab sweep-report DIR [--out FILE.html] [--bins K]`` prints the tables (a few rows per parameter,
under 80 lines for a 1000-run random design; the printed ones give the worst of two main metrics, the
CSV and the page every metric's worst and median), and writes the page FILE.html (self-contained:
tables, plots, the file of each sweep that wrote into the folder and the versions it ran with) with
the plots as PNG and the tables as CSV beside it, named after the page (``FILE_outcomes.png``,
``FILE_by_<parameter>.csv``), by default ``DIR_report/report.html`` next to the results.
"""
from __future__ import annotations

import base64
import html
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .sweep import MANIFEST, TIMING_PREFIX
from .tables import format_frame, write_csv, write_text

#: the metrics whose worst and median the tables give (those a row has)
METRICS = ("max_abs_e_y", "rms_e_y", "max_abs_alpha", "max_abs_RI", "max_abs_yaw_error")
#: of them, the ones the printed tables show (the CSV and the page have all)
PRINTED = ("max_abs_e_y", "max_abs_alpha")
#: a numeric parameter with more distinct values than this is binned
MAX_LEVELS = 10
#: default number of quantile bins of a continuous parameter
BINS = 5
#: outcomes, in the order the tables and plots give them, with their colours
OUTCOMES = {"within margins": "#2a9d3a", "outside margins": "#f0a020", "diverged": "#d62728", "error": "#333333"}
#: columns of a row that are not parameters
NOT_PARAMETERS = {"run_id", "scenario_sha", "plugin_sha", "error_at_step", "status", "error", "run_status", "diverged_at_t", "within_margins",
                  "binding_constraint"}
#: the cache of rows already read, inside the results folder (a leading _ keeps it out of the dataset)
CACHE = "_report_cache.parquet"


# --- reading -----------------------------------------------------------------------------------------

def read_rows(results) -> pd.DataFrame:
    """Every row of a sweep's folder, ordered by run id; the ones read before come from the cache."""
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq
    folder = Path(results)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: not a sweep's results folder")
    files = sorted(p.name for p in folder.glob("*.parquet") if not p.name.startswith(("_", ".")))
    if not files:
        raise FileNotFoundError(f"{folder}: no sweep rows (*.parquet) found")
    cache = folder / CACHE
    old, seen = None, set()
    if cache.exists():
        try:
            t = pq.read_table(cache)
            seen = set(json.loads(t.schema.metadata.get(b"latstab_files", b"[]")))
            old = t.to_pandas()
        except Exception:  # noqa: BLE001 - a stale or broken cache is read again from the parts
            old, seen = None, set()
    new = [f for f in files if f not in seen]
    if old is not None and set(files) < seen:      # parts went away: start again
        old, new = None, files
    frames = [old] if old is not None else []
    if new:
        frames.append(_read_parts([str(folder / f) for f in new]))
    df = pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
    missing = [c for c in ("run_id", "status") if c not in df]
    if missing:
        raise ValueError(f"{folder}: its Parquet rows are not a sweep's (no column {', '.join(missing)})")
    df = df.sort_values("run_id", kind="stable").reset_index(drop=True)
    if new:
        _write_cache(df, cache, files)
    return df


def _read_parts(paths: list) -> pd.DataFrame:
    """The part files as one frame: as one dataset (fast) where their schemas agree (a sweep's parts all
    share one), else file by file with their types promoted (a null column beside a typed one)."""
    import pyarrow as pa
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq
    try:
        return ds.dataset(paths, format="parquet").to_table().to_pandas()
    except (pa.ArrowException, ValueError):
        tables = [pq.read_table(p) for p in paths]
        return pa.concat_tables(tables, promote_options="permissive").to_pandas()


def _write_cache(df: pd.DataFrame, cache: Path, files: list) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    try:
        table = pa.Table.from_pandas(df, preserve_index=False)
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               b"latstab_files": json.dumps(files).encode()})
        tmp = cache.with_name(f".{cache.name}.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, cache)
    except (OSError, pa.ArrowException):      # a folder it cannot write to is read again next time
        pass


def read_manifest(results) -> list:
    """The records of the sweeps that wrote into the folder (``_sweep.json``: each one's name, file,
    versions and last start), or []."""
    path = Path(results) / MANIFEST
    try:
        return list(json.loads(path.read_text()).get("sweeps", []))
    except (OSError, ValueError, AttributeError):
        return []


# --- outcomes, parameters, bins ----------------------------------------------------------------------

def outcomes(df: pd.DataFrame) -> pd.Series:
    """Each row's outcome (``OUTCOMES``)."""
    status = df.get("status", pd.Series("ok", index=df.index)).astype(str)
    within = df.get("within_margins", pd.Series(False, index=df.index)).fillna(False).astype(bool)
    out = np.where(status == "error", "error",
                   np.where(status == "diverged", "diverged", np.where(within, "within margins", "outside margins")))
    return pd.Series(pd.Categorical(out, categories=list(OUTCOMES)), index=df.index, name="outcome")


@dataclass(frozen=True)
class Parameter:
    """A swept parameter: ``grid`` (its values kept), ``binned`` (quantile bins) or ``categorical``."""

    name: str
    kind: str
    levels: int


def parameters(df: pd.DataFrame) -> list[Parameter]:
    """The columns of a sweep that take more than one value: its parameters."""
    out = []
    for c in df.columns:
        if c in NOT_PARAMETERS or c.startswith(TIMING_PREFIX) or c in METRICS or _is_metric(c):
            continue
        n = df[c].nunique(dropna=True)
        if n < 2:
            continue
        numeric = pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
        out.append(Parameter(c, "binned" if numeric and n > MAX_LEVELS else "grid" if numeric else "categorical", n))
    return out


def _is_metric(c: str) -> bool:
    prefixes = ("max_", "rms_", "worst_", "violations_", "checkpoint_error", "final_", "road_", "controller_added",
                "straight_line", "not_optimal")
    return c.startswith(prefixes)


def binned(df: pd.DataFrame, p: Parameter, bins: int = BINS) -> pd.Series:
    """The parameter's value per row as a category: its value (grid, categorical) or its quantile bin."""
    if p.kind != "binned":
        return df[p.name].astype("category") if p.kind == "categorical" else df[p.name]
    return pd.qcut(df[p.name], q=bins, duplicates="drop")


def wilson(k, n, z: float = 1.959964) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % Wilson score interval of a share k/n (NaN where n = 0)."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        den = 1 + z * z / n
        mid = (p + z * z / (2 * n)) / den
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return mid - half, mid + half


def summary(df: pd.DataFrame, p: Parameter, bins: int = BINS, metrics=METRICS) -> pd.DataFrame:
    """One row per value or bin of ``p``: runs, outcomes, the share within margins with its interval,
    worst and median of each metric (over the runs that finished)."""
    key = binned(df, p, bins)
    oc = outcomes(df)
    counts = pd.crosstab(key, oc, dropna=False).reindex(columns=list(OUTCOMES), fill_value=0)
    t = pd.DataFrame(index=counts.index)
    t["runs"] = counts.sum(axis=1)
    t["completed"] = counts["within margins"] + counts["outside margins"]
    t["diverged"] = counts["diverged"]
    t["errors"] = counts["error"]
    finished = t.completed + t.diverged
    with np.errstate(invalid="ignore", divide="ignore"):
        t["within %"] = 100 * counts["within margins"] / finished
    lo, hi = wilson(counts["within margins"], finished)
    t["95 % interval"] = [f"{100 * a:.0f}-{100 * b:.0f}" if np.isfinite(a) else "-" for a, b in zip(lo, hi)]
    t["within lo %"], t["within hi %"] = 100 * lo, 100 * hi
    done = df[oc.isin(("within margins", "outside margins", "diverged"))]
    g = done.groupby(key[done.index], observed=False)
    for m in metrics:
        if m in df and df[m].notna().any():
            t[f"worst {m}"] = g[m].max()
            t[f"median {m}"] = g[m].median()
    t.index = [_label(v) for v in t.index]
    t.index.name = p.name
    return t


def _label(v) -> str:
    if isinstance(v, pd.Interval):
        return f"{v.left:.4g}-{v.right:.4g}"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def importance(df: pd.DataFrame, params: list[Parameter], bins: int = BINS) -> pd.DataFrame:
    """The parameters ranked by the spread (max - min) of the share within margins over their values or
    bins (bins with fewer than 5 finished runs left out); ties (an all-success sweep gives every one 0)
    broken by the relative spread of the median of the main metric (max |e_y|, else the yaw error)."""
    oc = outcomes(df)
    fin = oc.isin(("within margins", "outside margins", "diverged"))
    metric = next((m for m in ("max_abs_e_y", "max_abs_yaw_error") if m in df and df[m].notna().any()), None)
    rows = []
    for p in params:
        key = binned(df, p, bins)[fin]
        g = (oc[fin] == "within margins").groupby(key, observed=True)
        share = g.mean()[g.size() >= 5]
        row = {"parameter": p.name, "kind": p.kind, "values": p.levels,
               "share spread %": 100 * float(share.max() - share.min()) if len(share) > 1 else 0.0}
        if metric:
            med = df.loc[fin, metric].groupby(key, observed=True).median()
            scale = float(np.nanmedian(np.abs(df.loc[fin, metric]))) or 1.0
            row[f"{metric} median spread %"] = 100 * float(med.max() - med.min()) / scale if len(med) > 1 else 0.0
        rows.append(row)
    out = pd.DataFrame(rows)
    if not rows:
        return out
    keys = [c for c in out.columns if c.endswith("spread %")]
    return out.sort_values(keys, ascending=False, kind="stable").set_index("parameter")


# --- where it breaks ---------------------------------------------------------------------------------

@dataclass
class Boundary:
    """The p = 0.5 line of a logistic fit of success on (x, y): y = y0 + slope (x - x_mid), the 95 %
    interval of y at x_mid, and the first-parameter bin edge where the share falls below one half."""

    x: str
    y: str
    coef: np.ndarray
    slope: float
    y_mid: float
    y_mid_interval: tuple
    x_mid: float
    x_drop: tuple | None
    above: bool = True

    def describe(self) -> str:
        lo, hi = self.y_mid_interval
        side = "above" if self.above else "below"
        out = (f"margins hold {side} the line {self.y} = {self.y_mid:.4g} {self.slope:+.4g} ({self.x} - "
               f"{self.x_mid:.4g}) (logistic fit, p = 0.5; at {self.x} = {self.x_mid:.4g} the line's 95 % interval "
               f"is {self.y} in {lo:.4g}..{hi:.4g})")
        if self.x_drop is not None:
            out += (f"; over {self.x} alone the share within margins first falls below 50 % in the bin "
                    f"{self.x_drop[0]:.4g}-{self.x_drop[1]:.4g}")
        return out

    def y_at(self, x) -> np.ndarray:
        return self.y_mid + self.slope * (np.asarray(x, float) - self.x_mid)


def logistic_fit(X: np.ndarray, s: np.ndarray, l2: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """(coefficients [b0, b1, ...], their covariance) of P(s = 1) = 1/(1 + exp(-(b0 + X b))) by Newton's
    method with a small L2 penalty on b (not b0); X standardized by the caller."""
    n, k = X.shape
    Z = np.hstack([np.ones((n, 1)), X])
    pen = np.full(k + 1, l2 * n)
    pen[0] = 0.0
    b = np.zeros(k + 1)
    for _ in range(100):
        eta = np.clip(Z @ b, -35, 35)
        pr = 1 / (1 + np.exp(-eta))
        grad = Z.T @ (pr - s) + pen * b
        H = (Z * (pr * (1 - pr))[:, None]).T @ Z + np.diag(pen) + 1e-12 * np.eye(k + 1)
        step = np.linalg.solve(H, grad)
        b -= step
        if np.abs(step).max() < 1e-10:
            break
    return b, np.linalg.inv(H)


def boundary(df: pd.DataFrame, x: str, y: str, bins: int = BINS) -> Boundary | None:
    """Where the margins give out over parameters x and y (numeric); None without both outcomes."""
    oc = outcomes(df)
    fin = oc.isin(("within margins", "outside margins", "diverged")) & df[x].notna() & df[y].notna()
    s = (oc[fin] == "within margins").to_numpy(float)
    if s.size < 10 or s.min() == s.max():
        return None
    X = df.loc[fin, [x, y]].to_numpy(float)
    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd[sd == 0] = 1.0
    b, cov = logistic_fit((X - mu) / sd, s)
    if abs(b[2]) < 1e-12:
        return None
    # in original units: b0 + b1 (x - mu_x)/sd_x + b2 (y - mu_y)/sd_y = 0
    x_mid = float(mu[0])
    y_mid = float(mu[1] - sd[1] * b[0] / b[2])
    slope = float(-(b[1] / sd[0]) * sd[1] / b[2])
    # the boundary's y at x_mid, g(b) = mu_y - sd_y b0/b2: its variance by the delta method
    grad = np.array([-sd[1] / b[2], 0.0, sd[1] * b[0] / b[2] ** 2])
    half = 1.959964 * math.sqrt(max(float(grad @ cov @ grad), 0.0))
    drop = None
    px = Parameter(x, "binned" if df[x].nunique() > MAX_LEVELS else "grid", int(df[x].nunique()))
    key = binned(df[fin], px, bins)
    share = pd.Series(s, index=key.index).groupby(key, observed=True).mean()
    for k, v in share.items():
        if v < 0.5:
            drop = (float(k.left), float(k.right)) if isinstance(k, pd.Interval) else (float(k), float(k))
            break
    return Boundary(x=x, y=y, coef=b, slope=slope, y_mid=y_mid, y_mid_interval=(y_mid - half, y_mid + half),
                    x_mid=x_mid, x_drop=drop, above=bool(b[2] > 0))


# --- plots -------------------------------------------------------------------------------------------

def figures(df: pd.DataFrame, ranked: list[str], bins: int = BINS, found: Boundary | None = None) -> dict:
    """{name: matplotlib Figure}: outcomes over the two main parameters, the share within margins over
    the first's bins, and the success map on both's bins."""
    from .plotting import pyplot
    plt = pyplot()
    figs = {}
    oc = outcomes(df)
    params = {p.name: p for p in parameters(df)}
    numeric = [r for r in ranked if params[r].kind != "categorical"]
    if not numeric:
        return figs
    x = numeric[0]
    y = numeric[1] if len(numeric) > 1 else None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    rng = np.random.default_rng(0)
    for name, colour in OUTCOMES.items():
        sel = oc == name
        if not sel.any():
            continue
        xv = df.loc[sel, x].to_numpy(float)
        yv = df.loc[sel, y].to_numpy(float) if y else rng.uniform(-0.4, 0.4, sel.sum())
        ax.scatter(xv, yv, s=10 if len(df) < 5000 else 3, c=colour, alpha=0.7,
                   marker="x" if name == "error" else "o", label=f"{name} ({int(sel.sum())})")
    if found is not None and y:
        xs = np.linspace(df[x].min(), df[x].max(), 50)
        ax.plot(xs, found.y_at(xs), "k--", lw=1.2, label="boundary (p = 0.5)")
        ax.set_ylim(df[y].min() - 0.05 * np.ptp(df[y]), df[y].max() + 0.05 * np.ptp(df[y]))
    ax.set(xlabel=x, ylabel=y or "(jitter)", title=f"outcome of each run over {x}" + (f" and {y}" if y else ""))
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    _tidy(ax)
    figs["outcomes"] = fig
    # the share within margins over x's bins, with its intervals
    t = summary(df, params[x], bins, metrics=())
    fig, ax = plt.subplots(figsize=(7, 3.5))
    pos = np.arange(len(t))
    share = t["within %"].to_numpy(float)
    lo, hi = wilson(t["within %"].to_numpy(float) / 100 * (t.completed + t.diverged), t.completed + t.diverged)
    err = np.clip(np.nan_to_num([share - 100 * lo, 100 * hi - share]), 0.0, None)
    ax.errorbar(pos, share, yerr=err, fmt="o-", capsize=3, color="#2a9d3a")
    ax.set_xticks(pos, list(t.index), rotation=30, ha="right", fontsize=8)
    ax.set(xlabel=x, ylabel="within margins [%]", ylim=(-5, 105),
           title=f"within margins over {x} (95 % Wilson)")
    ax.grid(alpha=0.3)
    _tidy(ax)
    figs["share"] = fig
    if y:
        kx, ky = binned(df, params[x], bins), binned(df, params[y], bins)
        fin = oc.isin(("within margins", "outside margins", "diverged"))
        good = (oc == "within margins").astype(float)[fin]
        share = good.groupby([kx[fin], ky[fin]], observed=False).mean().unstack()
        count = good.groupby([kx[fin], ky[fin]], observed=False).size().unstack()
        fig, ax = plt.subplots(figsize=(7, 4.5))
        pct = 100 * share.to_numpy(float).T
        im = ax.imshow(pct, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto", origin="lower")
        for i in range(share.shape[0]):
            for j in range(share.shape[1]):
                n = count.iat[i, j]
                v = pct[j, i]
                ink = "white" if n and (v < 25 or v > 80) else "black"
                ax.text(i, j, f"{v:.0f}%\nn={n}" if n else "no runs", ha="center", va="center", fontsize=7, color=ink)
        ax.set_xticks(range(share.shape[0]), [_label(v) for v in share.index], rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(share.shape[1]), [_label(v) for v in share.columns], fontsize=8)
        ax.set(xlabel=x, ylabel=y, title="within margins on the two main parameters' bins")
        fig.colorbar(im, ax=ax, label="within margins [%]")
        _tidy(ax)
        figs["success_map"] = fig
    return figs


def _tidy(ax, most: int = 12) -> None:
    """Thin an axis's category ticks to at most ``most`` labels."""
    for axis, get, set_ in ((ax.xaxis, ax.get_xticks, ax.set_xticks), (ax.yaxis, ax.get_yticks, ax.set_yticks)):
        labels = axis.get_ticklabels()
        if len(labels) > most:
            step = math.ceil(len(labels) / most)
            ticks = get()
            set_(ticks[::step], [lab.get_text() for lab in labels][::step])


# --- the report --------------------------------------------------------------------------------------

@dataclass
class Report:
    """Everything a sweep report says: counts, the tables, the ranking, the boundary, the figures."""

    results: str
    rows: int
    counts: dict
    tables: dict
    ranking: pd.DataFrame
    boundary: Boundary | None
    figures: dict
    timing: pd.DataFrame | None
    manifest: list
    errors: pd.DataFrame

    def where_it_breaks(self) -> str:
        """The boundary, or why there is none."""
        if self.boundary is not None:
            return self.boundary.describe()
        c = self.counts
        finished = c["within margins"] + c["outside margins"] + c["diverged"]
        if finished and c["within margins"] == finished:
            return "every finished run is within margins: no boundary inside the design"
        if finished and c["within margins"] == 0:
            return "no finished run is within margins: no boundary inside the design"
        return "no boundary: fewer than two numeric parameters swept, or too few finished runs"

    def text(self) -> str:
        """The printed report: the counts, the ranking, a table per parameter, the boundary, the timings."""
        c = self.counts
        lines = [f"{self.results}: {self.rows} runs: {c['within margins']} within margins, {c['outside margins']} "
                 f"outside, {c['diverged']} diverged, {c['error']} errors"]
        if len(self.errors):
            lines.append(format_frame(self.errors.head(3), "first errors (all in errors.csv)"))
        if len(self.ranking):
            lines.append(format_frame(self.ranking, "\nparameters by the spread of the share within margins", 3))
        for name, t in self.tables.items():
            cols = ["runs", "completed", "diverged", "errors", "within %", "95 % interval"] + \
                   [c for c in t.columns if c.startswith("worst ") and c.removeprefix("worst ") in PRINTED]
            lines.append(format_frame(t[cols], f"\nby {name}", 3))
        lines.append("\n" + self.where_it_breaks())
        if self.timing is not None:
            lines.append(format_frame(self.timing, "\ntiming", 3))
        return "\n".join(lines)


def build(results, bins: int = BINS) -> Report:
    """The report of a sweep's folder (see the module card)."""
    df = read_rows(results)
    oc = outcomes(df)
    counts = {k: int((oc == k).sum()) for k in OUTCOMES}
    params = parameters(df)
    ranking = importance(df, params, bins)
    tables = {p.name: summary(df, p, bins) for p in params}
    ranked = list(ranking.index) if len(ranking) else []
    numeric = [r for r in ranked if next(p for p in params if p.name == r).kind != "categorical"]
    found = boundary(df, numeric[0], numeric[1], bins) if len(numeric) > 1 else None
    timing = [c for c in df.columns if c.startswith(TIMING_PREFIX)]
    tim = df[timing].describe().loc[["50%", "max"]] if timing else None
    errors = df.loc[oc == "error", ["run_id", "error"]].set_index("run_id") if "error" in df and "run_id" in df \
        else pd.DataFrame()
    return Report(results=str(results), rows=len(df), counts=counts, tables=tables, ranking=ranking,
                  boundary=found, figures=figures(df, ranked, bins, found), timing=tim,
                  manifest=read_manifest(results), errors=errors)


STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}h2{border-bottom:2px solid #888;margin-top:2em}img{max-width:100%;margin:0.5em 0}
pre{background:#f7f7f7;padding:0.6em;font-size:12px;overflow-x:auto}.note{color:#555;font-size:13px}"""


def write(report: Report, page: Path) -> list[Path]:
    """The page (self-contained) and, beside it, each figure as PNG and each table as CSV."""
    from .plotting import save
    folder, stem = page.parent, page.stem
    folder.mkdir(parents=True, exist_ok=True)
    written, imgs = [], []
    for name, fig in report.figures.items():
        path = save(fig, folder / f"{stem}_{name}.png")
        written.append(path)
        imgs.append(f'<img alt="{name}" src="data:image/png;base64,{base64.b64encode(path.read_bytes()).decode()}">')
    for name, t in report.tables.items():
        written.append(write_csv(t, folder / f"{stem}_by_{_file(name)}.csv"))
    for name, t in (("ranking", report.ranking), ("errors", report.errors), ("timing", report.timing)):
        if t is not None and len(t):
            written.append(write_csv(t, folder / f"{stem}_{name}.csv"))
    c = report.counts
    sweeps = report.manifest
    title = ", ".join(m.get("name", "") for m in sweeps) or Path(report.results).name
    parts = [f"<h1>Sweep report: {html.escape(title)}</h1>",
             f"<p class='note'>{html.escape(report.results)}: {report.rows} runs: {c['within margins']} within "
             f"margins, {c['outside margins']} outside, {c['diverged']} diverged, {c['error']} errors</p>"]
    parts.append(f"<h2>Where it breaks</h2><p>{html.escape(report.where_it_breaks())}</p>")
    parts += imgs
    if len(report.ranking):
        parts.append("<h2>Parameters by the spread of the share within margins</h2>"
                     + report.ranking.to_html(float_format=lambda v: f"{v:.3g}"))
    for name, t in report.tables.items():
        shown = t.drop(columns=["within lo %", "within hi %"])
        parts.append(f"<h2>By {html.escape(name)}</h2>" + shown.to_html(float_format=lambda v: f"{v:.4g}"))
    if report.timing is not None:
        parts.append("<h2>Timing</h2>" + report.timing.to_html(float_format=lambda v: f"{v:.3g}"))
    if len(report.errors):
        parts.append("<h2>Errors</h2>" + report.errors.head(50).to_html())
    if len(sweeps) > 1:
        parts.append(f"<h2>The sweeps</h2><p>{len(sweeps)} sweeps wrote rows into this folder; the tables take "
                     "them together.</p>")
    for m in sweeps:
        versions = ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items())
        parts.append(f"<h2>Sweep {html.escape(m.get('name', ''))}</h2><p class='note'>{m.get('runs', '?')} runs in "
                     f"its design; last started {html.escape(str(m.get('started', '')))}; {html.escape(versions)}</p>")
        if m.get("file_text"):
            parts.append(f"<pre>{html.escape(m['file_text'])}</pre>")
    text = (f"<!doctype html><html><head><meta charset='utf-8'><title>sweep report</title><style>{STYLE}</style>"
            f"</head><body>{''.join(parts)}</body></html>")
    written.insert(0, write_text(page, text))
    return written


def _file(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


def default_page(results) -> Path:
    """``<results>_report/report.html`` next to the results folder."""
    r = Path(results).resolve()
    return r.parent / f"{r.name}_report" / "report.html"


def run(args) -> int:
    from .cli_values import output_dir, output_file
    if args.out is not None and args.out_dir is not None:
        raise ValueError("--out and --out-dir: give one (the page, or the folder it goes to as report.html)")
    if args.out is not None and Path(args.out).suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"--out {args.out}: the page is HTML; give a file name ending in .html")
    read_rows(args.results)               # a folder without a sweep's rows is refused before any folder is made
    if args.out is not None:
        page = output_file(args.out, "--out")
    elif args.out_dir is not None:
        page = output_dir(args.out_dir, "--out-dir") / "report.html"
    else:
        page = default_page(args.results)
        output_dir(page.parent, "the report's folder")
    report = build(args.results, args.bins)
    print(report.text())
    written = write(report, page)
    print(f"\nwrote {written[0]} (self-contained) and {len(written) - 1} PNG and CSV files beside it")
    return 0
