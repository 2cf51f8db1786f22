"""Golden tables: the shipped ones hold, a perturbed controller weight is caught."""

from comparison.cli import main
from comparison.regress import compare, read_table


def test_shipped_golden_tables_hold(capsys):
    assert main(["regress"]) == 0
    assert "no regression" in capsys.readouterr().out


def test_perturbed_weight_is_a_regression(capsys):
    assert main(["regress", "dallara_overtake_nominal", "--set", "R=110"]) == 1
    out = capsys.readouterr().out
    assert "REGRESSION" in out and "max_abs_yaw_error" in out


def test_update_writes_tables_that_then_compare_equal(tmp_path, capsys):
    assert main(["regress", "ev_torque_vectoring", "--steps", "20", "--update", "--golden-dir", str(tmp_path)]) == 0
    table, meta = read_table(tmp_path / "ev_torque_vectoring.csv")
    assert meta == {"steps": 20}           # recorded, so that a plain regress reproduces it
    assert {"value", "abs_tol", "rel_tol"} <= set(table.columns) and "max_abs_RI" in table.index
    assert compare(table, table).ok.all()
    moved = table.copy()
    moved.loc["max_abs_RI", "value"] *= 1.01
    result = compare(moved, table)
    assert not result.ok["max_abs_RI"] and result.ok.drop("max_abs_RI").all()
    assert main(["regress", "ev_torque_vectoring", "--golden-dir", str(tmp_path)]) == 0
