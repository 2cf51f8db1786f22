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
    assert _ok(rows, {"crosscheck_max_du_scaled": 1.1e-5}) == {"crosscheck_max_du_scaled": False}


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
