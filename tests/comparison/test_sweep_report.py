"""The sweep report (comparison.sweep_report) on synthetic sweeps whose answer is known: a fake run
function decides each run's outcome from its parameters (margins hold below a known speed-friction
line), and the rows are written as the sweep writes them."""
import math

import matplotlib
import numpy as np
import pandas as pd
import pytest

from comparison.cli import main
from comparison.sweep import write_row
from comparison.sweep_report import (boundary, build, default_page, outcomes, parameters, read_rows, summary,
                                     wilson)


def true_speed_limit(mu):
    """The fake's boundary: margins hold below this speed [m/s] at friction scale mu."""
    return 40.0 + 50.0 * (mu - 0.7)


def fake_run(i, v, mu, c, controller="realtime"):
    """A run's row, decided by its parameters: within margins below the line, diverged in a corner,
    an error every 97th run."""
    status = "error" if i % 97 == 0 else "diverged" if (v > 58 and mu < 0.75) else "ok"
    return {"run_id": f"{i:06d}", "scenario": "dallara_overtake_nominal", "controller": controller, "steps": 100,
            "run.speed": v, "run.mu_scale": mu, "model_error.C_alpha": c, "status": status,
            "error": "ValueError: boom" if status == "error" else "",
            "within_margins": bool(v < true_speed_limit(mu)) if status == "ok" else False,
            "max_abs_e_y": 0.1 + 0.01 * v * (1.1 - mu), "max_abs_alpha": 0.05 + 0.002 * v, "rms_e_y": 0.05,
            "timing_run_s": 0.1}


@pytest.fixture(scope="module")
def random_sweep(tmp_path_factory):
    """1000 runs of a random design over speed 35-60, friction 0.7-1.0 and stiffness 0.8-1.2."""
    out = tmp_path_factory.mktemp("random") / "results"
    rng = np.random.default_rng(1)
    for i in range(1000):
        write_row(out, fake_run(i, rng.uniform(35, 60), rng.uniform(0.7, 1.0), rng.uniform(0.8, 1.2)))
    return out


def test_wilson_interval_against_hand_worked_values():
    lo, hi = wilson([0, 5, 10], [10, 10, 10])
    assert lo == pytest.approx([0.0, 0.236593, 0.722467], abs=1e-6)
    assert hi == pytest.approx([0.277533, 0.763407, 1.0], abs=1e-6)
    assert all(math.isnan(v) for v in wilson([0], [0])[0])


def test_the_outcomes_are_counted_apart(random_sweep):
    df = read_rows(random_sweep)
    oc = outcomes(df)
    errors = sum(1 for i in range(1000) if i % 97 == 0)
    assert (oc == "error").sum() == errors
    assert (oc == "diverged").sum() == ((df.status == "diverged")).sum() > 0
    assert (oc == "within margins").sum() + (oc == "outside margins").sum() == (df.status == "ok").sum()
    t = summary(df, next(p for p in parameters(df) if p.name == "run.speed"))
    assert t.runs.sum() == 1000 and t.errors.sum() == errors and t.diverged.sum() == (oc == "diverged").sum()


def test_a_random_design_is_binned_and_reads_in_under_80_lines(random_sweep, tmp_path):
    report = build(random_sweep)
    kinds = {p.name: p.kind for p in parameters(read_rows(random_sweep))}
    assert kinds == {"run.speed": "binned", "run.mu_scale": "binned", "model_error.C_alpha": "binned"}
    assert all(len(t) == 5 for t in report.tables.values())
    assert len(report.text().splitlines()) < 80
    assert list(report.ranking.index[:2]) == ["run.speed", "run.mu_scale"]
    for name, fig in report.figures.items():
        for ax in fig.axes:
            legend = ax.get_legend()
            assert legend is None or len(legend.get_texts()) <= 12, name
            assert len(ax.get_xticklabels()) <= 20 and len(ax.get_yticklabels()) <= 20, name
        matplotlib.pyplot.close(fig)


def test_the_boundary_is_recovered_within_one_bin(random_sweep):
    """The logistic boundary against the fake's line: at each speed bin's centre, the friction it gives
    is within one friction bin (0.06) of the true one; the share over speed alone first falls below
    one half in the bin that holds the line's speed at the sweep's median friction."""
    df = read_rows(random_sweep)
    found = boundary(df, "run.speed", "run.mu_scale")
    bin_width = (1.0 - 0.7) / 5
    for v in np.linspace(37.5, 57.5, 5):
        true_mu = 0.7 + (v - 40.0) / 50.0
        if 0.7 <= true_mu <= 1.0:
            assert abs(found.y_at(v) - true_mu) < bin_width, v
    lo, hi = found.y_mid_interval
    assert lo < found.y_mid < hi and hi - lo < bin_width
    assert found.above and "margins hold above the line run.mu_scale" in found.describe()
    v_cross = true_speed_limit(float(df["run.mu_scale"].median()))
    a, b = found.x_drop
    assert a - (b - a) <= v_cross <= b + (b - a)


def test_grid_values_are_kept_and_controllers_get_a_table(tmp_path):
    out = tmp_path / "grid"
    i = 0
    for ctrl in ("realtime", "cftoc"):
        for v in (40.0, 50.0, 60.0):
            for mu in (0.7, 1.0):
                write_row(out, fake_run(i + 1, v, mu, 1.0, ctrl))
                i += 1
    report = build(out)
    assert set(report.tables) == {"controller", "run.speed", "run.mu_scale"}
    assert list(report.tables["run.speed"].index) == ["40", "50", "60"]
    assert report.tables["controller"].runs.tolist() == [6, 6]


def test_a_running_sweep_is_read_as_far_as_it_is(tmp_path):
    """Rows written after a report are read by the next one (the cache of rows read grows, and a cache
    that names parts no longer there is dropped)."""
    out = tmp_path / "running"
    for i in range(20):
        write_row(out, fake_run(i + 1, 40.0 + i, 0.9, 1.0))
    assert len(read_rows(out)) == 20
    assert (out / "_report_cache.parquet").exists()
    for i in range(20, 35):
        write_row(out, fake_run(i + 1, 40.0 + i % 20, 0.8, 1.0))
    df = read_rows(out)
    assert len(df) == 35 and df.run_id.is_monotonic_increasing
    assert pd.read_parquet(out).shape[0] == 35          # the cache stays out of the rows' dataset
    (out / "part-000001.parquet").unlink()
    assert len(read_rows(out)) == 34


def test_the_page_goes_where_it_is_told(random_sweep, tmp_path, capsys):
    page = tmp_path / "pages" / "sweep.html"
    assert main(["sweep-report", str(random_sweep), "--out", str(page)]) == 0
    assert page.is_file() and (page.parent / "sweep_success_map.png").is_file()
    assert (page.parent / "sweep_by_run_speed.csv").is_file() and (page.parent / "sweep_timing.csv").is_file()
    text = page.read_text()
    assert "data:image/png;base64," in text and "Where it breaks" in text
    folder = tmp_path / "folder"
    assert main(["sweep-report", str(random_sweep), "--out-dir", str(folder)]) == 0
    assert (folder / "report.html").is_file()
    assert default_page(random_sweep) == random_sweep.parent / "results_report" / "report.html"
    capsys.readouterr()
    # no abbreviations: --out is not --out-dir, and --step is not --steps
    for argv in (["sweep-report", str(random_sweep), "--out-d", str(folder)], ["run", "dallara_overtake_nominal", "--step", "3"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2 and "unrecognized arguments" in capsys.readouterr().err


def test_parts_of_differing_types_are_read_together(tmp_path):
    """Parts written without the sweep's one schema (an error row's metric all null) still read as one
    frame, their types promoted."""
    out = tmp_path / "mixed"
    write_row(out, fake_run(1, 40.0, 0.9, 1.0))
    bad = fake_run(97, 50.0, 0.9, 1.0)
    bad.update(within_margins=None, max_abs_e_y=None)
    write_row(out, bad)
    df = read_rows(out)
    assert len(df) == 2 and df.max_abs_e_y.isna().tolist() == [False, True]
    assert outcomes(df).tolist() == ["within margins", "error"]


def test_what_is_not_a_sweep_is_refused_before_any_folder_is_made(tmp_path, capsys):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    pd.DataFrame({"a": [1, 2]}).to_parquet(foreign / "x.parquet")
    empty = tmp_path / "empty"
    empty.mkdir()
    for folder, why in ((foreign, "not a sweep's"), (empty, "no sweep rows"), (tmp_path / "none", "not a sweep's results")):
        assert main(["sweep-report", str(folder)]) == 2
        assert why in capsys.readouterr().err
        assert not (folder.parent / f"{folder.name}_report").exists()
    assert main(["sweep-report", str(foreign), "--out", str(tmp_path / "r.txt")]) == 2
    assert "give a file name ending in .html" in capsys.readouterr().err


def test_an_all_success_sweep_says_there_is_no_boundary(tmp_path):
    out = tmp_path / "good"
    for i in range(30):
        write_row(out, fake_run(i + 1, 36.0 + 0.1 * i, 0.95 - 0.001 * i, 1.0))
    report = build(out)
    assert report.boundary is None
    assert report.where_it_breaks() == "every finished run is within margins: no boundary inside the design"
    assert "no boundary inside the design" in report.text()
    # the tie at a zero spread is broken by how much the error moves: speed first
    assert report.ranking.index[0] == "run.speed"


def test_the_page_names_every_sweep_that_wrote_into_the_folder(tmp_path):
    from comparison.sweep import write_manifest
    out = tmp_path / "two"
    for i in range(12):
        write_row(out, fake_run(i + 1, 40.0 + i, 0.9, 1.0))
    for name in ("first", "second", "first"):
        write_manifest(out, {"name": name, "runs": [{}] * 3, "path": None})
    page = tmp_path / "page" / "two.html"
    assert main(["sweep-report", str(out), "--out", str(page)]) == 0
    text = page.read_text()
    assert "Sweep report: first, second" in text or "Sweep report: second, first" in text
    assert "2 sweeps wrote rows into this folder" in text
