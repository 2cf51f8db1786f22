"""``latstab run``, ``compare`` and ``report`` end to end (short runs)."""
import numpy as np
import pytest

from comparison.cli import main
from comparison.compare import compare_controllers
from comparison.closed_loop import run_closed_loop
from comparison.metrics import closed_loop_cost
from vehicle.scenarios import load_scenario


def test_compare_three_controllers_agree_closely_on_a_short_overtake():
    table, trajs, agreement = compare_controllers("dallara_overtake_nominal", ("realtime", "cftoc", "nmpc"),
                                                  steps=12, agreement_every=4)
    assert set(trajs) == {"realtime", "cftoc", "nmpc"} and (table.not_optimal == 0).all()
    # same linear problem: realtime and CFTOC drive the plant the same way
    assert np.allclose(trajs["realtime"].steer_fl, trajs["cftoc"].steer_fl, atol=1e-6)
    # the same closed loop costs the same (the other solver is the oracle) ...
    assert table.closed_loop_cost["realtime"] == pytest.approx(table.closed_loop_cost["cftoc"], rel=1e-9)
    # ... and the NMPC's differs at second order only, at this gentle start (measured: 1.9e-4)
    assert abs(table.cost_ratio_vs_nmpc["realtime"] - 1.0) < 2e-3
    assert table.cost_ratio_vs_nmpc["nmpc"] == 1.0
    assert agreement.du_scaled.max() < 1e-5


def test_closed_loop_cost_counts_state_and_input_terms():
    """A torque moved by 10 N m more at every step adds exactly R (2 dU + 10) 10 per step after the
    first to the cost of the realized loop (the hand-worked sum is in test_metrics)."""
    sc = load_scenario("ev_torque_vectoring")
    df = run_closed_loop(sc, "realtime", steps=5)
    base = closed_loop_cost(df, sc)
    moved = df.copy()
    moved["torque_rl"] += np.arange(len(df)) * 10.0     # 10 N m more increment each step
    dU = np.diff(df.torque_rl.to_numpy())
    R_rl = sc.settings.R[2]
    assert closed_loop_cost(moved, sc) - base == pytest.approx(R_rl * np.sum((dU + 10.0) ** 2 - dU ** 2),
                                                                rel=1e-9)


def test_run_compare_report_commands(tmp_path, capsys):
    assert main(["run", "dallara_overtake_nominal", "--steps", "8", "--noise", "v_y=0.01",
                 "--out-dir", str(tmp_path / "run")]) == 0
    assert "closed_loop_cost" in capsys.readouterr().out
    assert (tmp_path / "run" / "dallara_overtake_nominal" / "slip_angles.png").exists()
    assert main(["compare", "dallara_overtake_nominal", "--controllers", "realtime", "cftoc", "--steps", "8",
                 "--every", "4", "--out-dir", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert "open-loop agreement" in out and "solve_p99_ms" in out
    assert (tmp_path / "cmp" / "dallara_overtake_nominal" / "tire_loads.png").exists()
    report = tmp_path / "r.html"
    assert main(["report", "dallara_overtake_nominal", "--controllers", "realtime", "cftoc", "--steps", "6",
                 "--out", str(report)]) == 0
    text = report.read_text()
    assert text.count("data:image/png;base64,") >= 4 and "<table" in text and "max_abs_alpha" in text
