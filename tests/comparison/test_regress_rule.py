"""The regression rule on crafted tables: |new - golden| <= abs_tol + rel_tol |golden| per metric,
an agreement bound for the cross-check metrics, and a missing or one-sided NaN metric is a regression."""
import numpy as np
import pandas as pd
import pytest

from comparison.regress import _tolerance, compare


def _table(rows):
    return pd.DataFrame([{"metric": m, "value": v, "abs_tol": a, "rel_tol": r} for m, v, a, r in rows]).set_index("metric")


def _ok(golden_rows, new_values):
    g = _table(golden_rows)
    n = _table([(m, new_values[m], 0.0, 0.0) for m in new_values])
    return compare(n, g)["ok"].to_dict()


@pytest.mark.parametrize("g, n, ok", [
    (100.0, 100.0 + 0.0099, True),          # allowed = 1e-6 + 1e-4 * 100 = 0.010001
    (100.0, 100.0 + 0.0101, False),
    (-100.0, -100.0 - 0.0099, True),        # the relative part scales with |golden|
    (-100.0, -100.0 + 0.0101, False),
    (0.0, 9e-7, True),                       # at zero only the absolute part is left
    (0.0, 1.1e-6, False),
])
def test_absolute_plus_relative_tolerance(g, n, ok):
    assert _ok([("rms_e_y", g, 1e-6, 1e-4)], {"rms_e_y": n}) == {"rms_e_y": ok}


def test_counts_must_not_move():
    assert _ok([("violations_RI", 3.0, 0.0, 0.0)], {"violations_RI": 3.0}) == {"violations_RI": True}
    assert _ok([("violations_RI", 3.0, 0.0, 0.0)], {"violations_RI": 4.0}) == {"violations_RI": False}


def test_crosscheck_metrics_are_a_bound_not_a_value():
    """An agreement better than the golden run's is no regression; one above the bound is."""
    rows = [("crosscheck_max_du_scaled", 3e-12, 1e-5, 0.0)]
    assert _ok(rows, {"crosscheck_max_du_scaled": 9e-6}) == {"crosscheck_max_du_scaled": True}
    assert _ok(rows, {"crosscheck_max_du_scaled": 1e-5}) == {"crosscheck_max_du_scaled": True}      # at the bound
    assert _ok(rows, {"crosscheck_max_du_scaled": 1.1e-5}) == {"crosscheck_max_du_scaled": False}
    # far better than a poor golden run: still no regression (a value rule would call it one)
    assert _ok([("crosscheck_max_cost_gap", 5e-5, 1e-6, 0.0)], {"crosscheck_max_cost_gap": 1e-7}) == \
        {"crosscheck_max_cost_gap": True}


def test_nan_and_missing_metrics():
    rows = [("max_abs_RI", np.nan, 1e-6, 1e-4), ("rms_e_y", 1.0, 1e-6, 1e-4)]
    assert _ok(rows, {"max_abs_RI": np.nan, "rms_e_y": 1.0}) == {"max_abs_RI": True, "rms_e_y": True}
    assert _ok(rows, {"max_abs_RI": 0.3, "rms_e_y": 1.0})["max_abs_RI"] is False       # NaN on one side
    assert _ok(rows, {"rms_e_y": 1.0})["max_abs_RI"] is False                           # gone from the new table
    assert _ok([("rms_e_y", 1.0, 1e-6, 1e-4)], {"rms_e_y": 1.0, "rms_new": 2.0})["rms_new"] is False  # not golden


def test_tolerances_are_chosen_by_prefix():
    assert _tolerance("rms_yaw_error") == (1e-6, 1e-4)
    assert _tolerance("violations_rear_slip") == (0, 0)
    assert _tolerance("not_optimal") == (0, 0)
    assert _tolerance("worst_RI") == (1e-6, 1e-3)
    assert _tolerance("crosscheck_max_cost_gap") == (1e-6, 0)
    assert _tolerance("something_else") == (1e-6, 1e-4)


def test_the_comparison_table_reports_every_metric_with_its_figures():
    """Every metric of either table gets a row (sorted), with golden, new, diff and allowed; a missing
    one shows what is known and no diff."""
    g = _table([("a_gone", 1.0, 1e-6, 1e-4), ("b_kept", 2.0, 0.5, 0.25), ("c_gone", 3.0, 1e-6, 1e-4)])
    n = _table([("b_kept", 2.75, 0.0, 0.0), ("d_new", 4.0, 0.0, 0.0)])
    out = compare(n, g)
    assert list(out.index) == ["a_gone", "b_kept", "c_gone", "d_new"]
    assert list(out.columns) == ["golden", "new", "diff", "allowed", "ok"]
    assert out.loc["b_kept", "golden"] == 2.0 and out.loc["b_kept", "new"] == 2.75
    assert out.loc["b_kept", "diff"] == pytest.approx(0.75) and out.loc["b_kept", "allowed"] == pytest.approx(1.0)
    assert bool(out.loc["b_kept", "ok"])
    for m, gold, new in (("a_gone", 1.0, np.nan), ("c_gone", 3.0, np.nan), ("d_new", np.nan, 4.0)):
        row = out.loc[m]
        assert not bool(row["ok"]) and np.isnan(row["diff"]) and np.isnan(row["allowed"])
        assert (np.isnan(row["golden"]) if np.isnan(gold) else row["golden"] == gold)
        assert (np.isnan(row["new"]) if np.isnan(new) else row["new"] == new)


def test_golden_names_settings_text_and_table_metadata_round_trip(tmp_path):
    from comparison.regress import _settings_text, golden_dir, golden_name, read_table
    assert golden_name("ev") == "ev.csv"
    assert golden_name("ev", "cftoc") == "ev__cftoc.csv"
    assert golden_name("ev", "realtime", "commonroad-mb") == "ev__commonroad-mb.csv"
    assert golden_name("ev", "my.mod:Ctl", "pkg:plant") == "ev__my.mod-Ctl__pkg-plant.csv"
    assert (golden_dir() / "ev_torque_vectoring.csv").is_file()
    text = _settings_text({"R": (100.0, 2.5), "N": 20, "friction_circle": False, "P": "dare"})
    assert text == "R=100.0,2.5 N=20 friction_circle=false P=dare"
    assert _settings_text({"P": "Q"}) == "P=Q"            # only booleans are lower-cased
    f = tmp_path / "t.csv"
    f.write_text(f"# steps = 40\n# set = {text}\nmetric,value,abs_tol,rel_tol\nrms_e_y,0.5,1e-06,0.0001\n")
    table, meta = read_table(f)
    assert list(table.index) == ["rms_e_y"] and table.value["rms_e_y"] == 0.5
    assert meta == {"steps": 40, "set": {"R": (100.0, 2.5), "N": 20, "friction_circle": False, "P": "dare"}}
    g = tmp_path / "plain.csv"
    g.write_text("metric,value,abs_tol,rel_tol\nrms_e_y,0.5,1e-06,0.0001\n")
    assert read_table(g)[1] == {}


def test_update_refuses_a_diverged_run_or_a_non_finite_metric():
    from comparison.regress import _refuse_non_finite
    ok = _table([("rms_e_y", 1.0, 1e-6, 1e-4), ("max_abs_RI", np.nan, 1e-6, 1e-4)])
    _refuse_non_finite("x", ok, {"status": "completed", "missing": ["RI"]})     # RI missing: NaN allowed
    with pytest.raises(ValueError, match="metric max_abs_RI is nan"):
        _refuse_non_finite("x", ok, {"status": "completed", "missing": []})
    with pytest.raises(ValueError, match="^x: the closed loop diverged \\(spin\\); no golden table written$"):
        _refuse_non_finite("x", ok, {"status": "diverged", "diverged_reason": "spin"})
    with pytest.raises(ValueError, match="metric max_abs_RI is nan; no golden table written$"):
        _refuse_non_finite("x", ok, {"status": "completed"})           # nothing recorded as missing
    with pytest.raises(ValueError, match="metric rms_e_y is inf"):
        _refuse_non_finite("x", _table([("rms_e_y", np.inf, 1e-6, 1e-4)]), {"status": "completed", "missing": ["RI"]})


def test_the_table_is_of_the_steps_asked_for():
    """``compute`` runs the closed loop for the steps it is given (the final lateral position of a
    4-step and a 6-step EV run, against the closed loop run directly)."""
    from comparison.closed_loop import run_closed_loop
    from comparison.regress import compute
    from vehicle.scenarios import load_scenario
    sc = load_scenario("ev_torque_vectoring")
    for steps in (4, 6):
        direct = run_closed_loop(sc, "realtime", steps=steps)
        assert compute("ev_torque_vectoring", steps).value["final_y"] == pytest.approx(direct.y.iloc[-1], abs=1e-12)


def test_a_scenario_without_a_table_fails_and_the_next_is_still_checked(tmp_path, capsys):
    import re
    from comparison.cli import main
    gold = str(tmp_path)
    assert main(["regress", "ev_torque_vectoring", "--steps", "4", "--update", "--golden-dir", gold]) == 0
    capsys.readouterr()
    assert main(["regress", "dallara_overtake_nominal", "ev_torque_vectoring", "--steps", "4", "--golden-dir", gold]) == 1
    out = capsys.readouterr().out
    assert f"dallara_overtake_nominal: no golden table at {tmp_path / 'dallara_overtake_nominal.csv'}" in out
    assert re.search(r"\nev_torque_vectoring: \d+ metrics within tolerance\n", out), out
    assert out.rstrip().endswith("REGRESSION in ['dallara_overtake_nominal']")
