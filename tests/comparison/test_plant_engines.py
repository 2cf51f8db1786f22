"""Whole closed loops of both paper vehicles on the compiled plant and on its Python-float oracle.

The two engines evaluate the same equations in different orders, so single steps agree to
rounding (tests/vehicle/test_compiled_plant.py).  The Dallara's loop keeps that agreement to the
end.  The EV's torque-vectoring limit case amplifies a 1e-12 difference about tenfold every 25
steps (measured: 1e-12 at step 9, 1e-7 at step 75, 1e-2 at step 200), as any two roundings would,
so its steps are compared tightly until step 100 and its metrics over the whole run.
"""
import numpy as np
import pytest

from comparison.closed_loop import run_closed_loop
from comparison.metrics import trajectory_metrics
from vehicle.scenarios import load_scenario

TIMING = {"solve_time", "step_time"}


def _rel_error(fast, slow, rows):
    num = [c for c in fast.columns if c not in TIMING and fast[c].dtype.kind == "f"]
    a, b = fast[num].to_numpy()[:rows], slow[num].to_numpy()[:rows]
    assert np.array_equal(np.isnan(a), np.isnan(b))
    scale = np.nanmax(np.abs(b), axis=0) + 1e-12
    err = np.nan_to_num(np.nanmax(np.abs(a - b), axis=0) / scale)
    return dict(zip(num, err))


@pytest.mark.parametrize("name, tight_rows, tol", [("dallara_overtake_nominal", None, 1e-9),
                                                   ("ev_torque_vectoring_limit", 100, 1e-6)])
def test_compiled_and_python_plants_give_one_trajectory(name, tight_rows, tol):
    sc = load_scenario(name)
    fast = run_closed_loop(sc)
    slow = run_closed_loop(sc, plant={"kind": "latstab", "engine": "python"})
    assert fast.attrs["status"] == slow.attrs["status"] == "completed"
    assert len(fast) == len(slow) == sc.steps
    err = _rel_error(fast, slow, tight_rows)
    assert max(err.values()) < tol, err
    assert (fast["status"] == slow["status"]).all() and (fast["phase"] == slow["phase"]).all()
    mf, ms = trajectory_metrics(fast, sc), trajectory_metrics(slow, sc)
    for k, v in ms.items():
        if isinstance(v, float) and np.isfinite(v):
            assert mf[k] == pytest.approx(v, rel=1e-3, abs=1e-9), k
