"""The NL-file route's guard says what it refuses, why and what to use instead."""
import pytest

from reference import FormulationError
from reference.ipopt_bridge import check_nl_safe
from tests.reference.test_bridge import _nl_bug_model


def test_the_refusal_names_the_expression_the_notes_and_the_other_route():
    with pytest.raises(FormulationError) as err:
        check_nl_safe(_nl_bug_model())
    assert str(err.value) == ("named Expression force holds a mutable Param or fixed Var: Pyomo's NL writer "
                              "silently drops its coefficient on reuse (IPOPT_NOTES.md); use IpoptSession instead")


class _RecordingIpopt:
    """Stands in for SolverFactory('ipopt'): keeps the options and the solve's keywords, and ends
    'infeasible' as a real executable would on an infeasible NL file."""

    def __init__(self):
        self.options, self.kwargs = {}, None

    def solve(self, model, **kwargs):
        from types import SimpleNamespace
        self.kwargs = kwargs
        return SimpleNamespace(solver=SimpleNamespace(termination_condition="infeasible",
                                                      message="Converged to a locally infeasible point."))


def test_the_nl_route_passes_its_options_and_reports_a_failed_solve(monkeypatch):
    """No ipopt executable is needed to see what the NL route asks of one: tol 1e-8 and
    bound_relax_factor 0 (IPOPT_NOTES.md: bounds are kept exactly), a user's option over a default,
    the solution not loaded before the status is read, and a non-optimal end reported with its
    condition and Ipopt's message."""
    import pyomo.environ as pyo

    import reference.ipopt_bridge as bridge
    rec = _RecordingIpopt()
    monkeypatch.setattr(bridge, "nl_ipopt_available", lambda: True)
    monkeypatch.setattr(bridge.pyo, "SolverFactory", lambda name: rec if name == "ipopt" else None)
    m = pyo.ConcreteModel()
    m.x = pyo.Var(bounds=(0, 1))
    m.obj = pyo.Objective(expr=(m.x - 2) ** 2)
    with pytest.raises(RuntimeError) as err:
        bridge.solve_nl(m, {"max_iter": 7, "tol": 1e-6})
    assert rec.options == {"tol": 1e-6, "bound_relax_factor": 0.0, "max_iter": 7}
    assert rec.kwargs["load_solutions"] is False and not rec.kwargs.get("tee", False)
    assert str(err.value) == "ipopt (NL route) ended with infeasible: Converged to a locally infeasible point."
    rec2 = _RecordingIpopt()
    monkeypatch.setattr(bridge.pyo, "SolverFactory", lambda name: rec2)
    with pytest.raises(RuntimeError):
        bridge.solve_nl(m)
    assert rec2.options == {"tol": 1e-8, "bound_relax_factor": 0.0}


def test_without_an_executable_the_nl_route_points_to_cyipopt(monkeypatch):
    import pyomo.environ as pyo

    import reference.ipopt_bridge as bridge
    monkeypatch.setattr(bridge, "nl_ipopt_available", lambda: False)
    m = pyo.ConcreteModel()
    m.x = pyo.Var()
    m.obj = pyo.Objective(expr=m.x ** 2)
    with pytest.raises(RuntimeError) as err:
        bridge.solve_nl(m)
    assert str(err.value) == ("no ipopt executable on this machine: use IpoptSession (cyipopt), "
                              "which needs only the pip-installed cyipopt-wheels")
