"""``latstab report``: one self-contained HTML file of the comparison tables and plots."""
from __future__ import annotations

import base64
import datetime as _dt
import html
from pathlib import Path

from vehicle.scenarios import load_scenario

from .bench_realtime import machine
from .tables import write_text
from .compare import COLUMNS, compare_controllers, plot_comparison

STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3}h2{border-bottom:2px solid #888;margin-top:2em}img{max-width:100%;margin:0.5em 0}
.note{color:#555;font-size:13px}"""


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}">'


def build_report(scenarios, controllers=("realtime", "cftoc", "nmpc"), steps=None, work_dir=Path("out/report"),
                 progress=None, plant=None) -> str:
    """The report's HTML text (images inlined)."""
    parts = ["<h1>latstab: realtime MPC vs Pyomo/Ipopt reference</h1>",
             f'<p class="note">{_dt.datetime.now().isoformat(timespec="seconds")}; {html.escape(machine())}</p>']
    for name in scenarios:
        sc = load_scenario(name)
        table, trajs, agreement = compare_controllers(sc, controllers, steps, progress=progress, plant=plant)
        cols = [c for c in COLUMNS if c in table]
        parts.append(f"<h2>{html.escape(sc.name)}</h2><p>{html.escape(sc.description)}</p>")
        parts.append(table[cols].T.to_html(float_format=lambda v: f"{v:.4g}"))
        if agreement is not None:
            ok = agreement[(agreement.reference_status == "optimal") & (agreement.realtime_status == "optimal")]
            parts.append(f"<p>Open-loop agreement of the realtime QP with the CFTOC on {len(agreement)} of the "
                         f"realtime run's problems: max |du|/range {ok.du_scaled.max():.2e}, "
                         f"max relative cost gap {ok.cost_gap.max():.2e} "
                         f"(tolerances 1e-5 and 1e-6).</p>")
        for path in plot_comparison(sc, trajs, Path(work_dir) / sc.name):
            parts.append(_img(path))
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>latstab report</title>"
            f"<style>{STYLE}</style></head><body>{''.join(parts)}</body></html>")


def run(args) -> int:
    from .progress import Progress
    from .cli_values import output_file
    out = output_file(args.out, "--out")
    bar = Progress("report")
    text = build_report(args.scenario, tuple(args.controllers), args.steps, progress=bar.update, plant=args.plant)
    bar.close()
    write_text(out, text)
    print(f"wrote {out} ({len(text) / 1e6:.1f} MB, self-contained)")
    return 0
