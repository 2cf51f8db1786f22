"""Real Ipopt for Pyomo models on a pip-only machine (IPOPT_NOTES.md).

Model card
----------
:class:`CompiledModel` reads a Pyomo model once: its unfixed variables, its
mutable Params, the objective and the active constraints.  Each is translated
to CasADi SX (:mod:`reference.casadi_walker`) and differentiated exactly:
gradient, sparse constraint Jacobian, lower triangle of the Lagrangian
Hessian.  :class:`CasadiIpoptProblem` implements PyNumero's
``CyIpoptProblemInterface`` over those functions, and
:func:`solve` hands it to PyNumero's ``CyIpoptSolver`` (cyipopt, Ipopt 3.14
with MUMPS, from the ``cyipopt-wheels`` package): no ASL, no AMPL executable.

Persistence: the translation is done once; later solves read the current
values of the mutable Params (or a parameter vector) and start from the
previous primal solution.  Bounds Ipopt sees are fixed at construction, so formulations put
every parameter-dependent bound into a constraint body with constant bounds;
:class:`CompiledModel` refuses a model that does not.

Statuses: ``optimal`` (Ipopt's Solve_Succeeded) only; ``acceptable``,
``infeasible``, ``iteration_limit`` and ``error`` are failures, reported with
Ipopt's own message.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pyomo.environ as pyo
from pyomo.contrib.pynumero.algorithms.solvers.cyipopt_solver import CyIpoptSolver
from pyomo.contrib.pynumero.interfaces.cyipopt_interface import CyIpoptProblemInterface

from .casadi_walker import CasadiWalker

DEFAULT_OPTIONS = {
    "tol": 1e-8,
    "max_iter": 200,
    "linear_solver": "mumps",
    "print_level": 0,
    "sb": "yes",
    # Ipopt relaxes bounds by 1e-8 by default; exact-penalty slacks (s >= 0 at a
    # price of 1e6 per unit) then sit at -1e-8 and the reported cost is 0.5 % low
    "bound_relax_factor": 0.0,
    # Ipopt's unscaled complementarity test (1e-4 by default) lets each exact-penalty slack
    # keep ~1e-4 of cost: with 100 slacks the cost was 1e-5 relative off the QP's
    "compl_inf_tol": 1e-10,
}

#: Ipopt ApplicationReturnStatus -> normalized status.
_STATUS = {0: "optimal", 1: "acceptable", 2: "infeasible", -1: "iteration_limit", 6: "acceptable"}


class FormulationError(ValueError):
    """A Pyomo model the bridge cannot hand to Ipopt as it stands."""


@dataclass
class IpoptResult:
    """One Ipopt solve.

    Attributes
    ----------
    x : ndarray
        Primal solution in :attr:`CompiledModel.variables` order.
    status : str
        ``optimal``, ``acceptable``, ``infeasible``, ``iteration_limit`` or ``error``.
    message : str
        Ipopt's own status message.
    iterations : int
    solve_time : float
        Wall time of the Ipopt call [s].
    objective : float
    """

    x: np.ndarray
    status: str
    message: str
    iterations: int
    solve_time: float
    objective: float
    multipliers: np.ndarray = None

    @property
    def ok(self) -> bool:
        """True only for Ipopt's Solve_Succeeded."""
        return self.status == "optimal"


def _is_constant(expr) -> bool:
    if expr is None:
        return True
    if type(expr) in (int, float):
        return True
    return pyo.value(expr, exception=False) is not None and expr.is_fixed() and not _has_mutable_param(expr)


def _has_mutable_param(expr) -> bool:
    from pyomo.core.expr.visitor import identify_mutable_parameters
    return any(True for _ in identify_mutable_parameters(expr))


class CompiledModel:
    """A Pyomo model translated to CasADi functions, built once.

    Parameters
    ----------
    model : pyomo ConcreteModel
        One active objective; constraints with constant bounds.
    """

    def __init__(self, model):
        self.model = model
        self.variables = [v for v in model.component_data_objects(pyo.Var, active=True, descend_into=True)
                          if not v.fixed]
        self.params = [d for comp in model.component_objects(pyo.Param, descend_into=True) if comp.mutable
                       for d in comp.values()]
        objectives = list(model.component_data_objects(pyo.Objective, active=True, descend_into=True))
        if len(objectives) != 1:
            raise FormulationError(f"the model needs exactly one active objective, has {len(objectives)}")
        self.constraints = list(model.component_data_objects(pyo.Constraint, active=True, descend_into=True))
        for v in self.variables:
            for bound in (v.lower, v.upper):
                if bound is not None and _has_mutable_param(bound):
                    raise FormulationError(f"variable {v.name} has a bound depending on a mutable Param; "
                                           "put it in a constraint so Ipopt sees new values")
        n, npar = len(self.variables), len(self.params)
        x, p = ca.SX.sym("x", n), ca.SX.sym("p", npar)
        walk = CasadiWalker({id(v): i for i, v in enumerate(self.variables)},
                            {id(q): i for i, q in enumerate(self.params)}, x, p)
        obj = objectives[0]
        f = walk(obj.expr) * (1.0 if obj.sense == pyo.minimize else -1.0)
        rows, lo, hi = [], [], []
        for con in self.constraints:
            for bound in (con.lower, con.upper):
                if not _is_constant(bound):
                    raise FormulationError(f"constraint {con.name} has a parameter-dependent bound; "
                                           "move the parameter into the constraint body")
            rows.append(walk(con.body))
            lo.append(-np.inf if con.lower is None else float(pyo.value(con.lower)))
            hi.append(np.inf if con.upper is None else float(pyo.value(con.upper)))
        g = ca.vertcat(*rows) if rows else ca.SX(0, 1)
        self.g_lb, self.g_ub = np.array(lo), np.array(hi)
        self.x_lb = np.array([-np.inf if v.lb is None else v.lb for v in self.variables], dtype=float)
        self.x_ub = np.array([np.inf if v.ub is None else v.ub for v in self.variables], dtype=float)
        lam, sigma = ca.SX.sym("lam", g.shape[0]), ca.SX.sym("sigma")
        J = ca.jacobian(g, x)
        Hl = ca.tril(ca.hessian(sigma * f + ca.dot(lam, g), x)[0])
        self.f = ca.Function("f", [x, p], [f])
        self.grad = ca.Function("grad", [x, p], [ca.gradient(f, x)])
        self.g = ca.Function("g", [x, p], [g])
        self.jac = ca.Function("con_jac", [x, p], [J])
        self.hess = ca.Function("lag_hess", [x, p, lam, sigma], [Hl])
        self.jac_structure = tuple(np.array(a, dtype=int) for a in J.sparsity().get_triplet())
        self.hess_structure = tuple(np.array(a, dtype=int) for a in Hl.sparsity().get_triplet())
        self.n, self.m = n, g.shape[0]

    def param_values(self) -> np.ndarray:
        """Current values of the mutable Params, in :attr:`params` order."""
        return np.array([q.value for q in self.params], dtype=float)

    def store_params(self, p: np.ndarray) -> None:
        """Write a parameter vector back into the Pyomo Params."""
        for q, val in zip(self.params, p):
            q.set_value(float(val))

    def var_values(self) -> np.ndarray:
        """Current values of the variables (None read as 0)."""
        return np.array([0.0 if v.value is None else v.value for v in self.variables], dtype=float)

    def load(self, x: np.ndarray) -> None:
        """Write a primal point back into the Pyomo variables."""
        for v, val in zip(self.variables, x):
            v.set_value(float(val), skip_validation=True)


class CasadiIpoptProblem(CyIpoptProblemInterface):
    """PyNumero's CyIpopt problem interface over a :class:`CompiledModel`."""

    def __init__(self, compiled: CompiledModel):
        self.c = compiled
        self.p = compiled.param_values()
        self.iterations = 0
        super().__init__()

    # bounds and start
    def x_init(self):
        return self.c.var_values()

    def x_lb(self):
        return self.c.x_lb

    def x_ub(self):
        return self.c.x_ub

    def g_lb(self):
        return self.c.g_lb

    def g_ub(self):
        return self.c.g_ub

    def scaling_factors(self):
        return None, None, None

    # evaluations (p fixed during a solve)
    def objective(self, x):
        return float(self.c.f(x, self.p))

    def gradient(self, x):
        return np.asarray(self.c.grad(x, self.p)).ravel()

    def constraints(self, x):
        return np.asarray(self.c.g(x, self.p)).ravel()

    def jacobianstructure(self):
        return self.c.jac_structure

    def jacobian(self, x):
        return np.asarray(self.c.jac(x, self.p).nonzeros())

    def hessianstructure(self):
        return self.c.hess_structure

    def hessian(self, x, y, obj_factor):
        return np.asarray(self.c.hess(x, self.p, y, obj_factor).nonzeros())

    def intermediate(self, alg_mod, iter_count, *args):
        self.iterations = iter_count
        return True


class IpoptSession:
    """A persistent Ipopt solve of one compiled Pyomo model.

    Parameters
    ----------
    model : pyomo ConcreteModel
        Built once; its mutable Params may change between solves.
    options : dict, optional
        Ipopt options on top of :data:`DEFAULT_OPTIONS` (tol 1e-8, mumps).
    warm_start : bool
        Start each solve from the previous primal-dual solution.
    """

    def __init__(self, model, options: dict | None = None, warm_start: bool = True):
        self.compiled = CompiledModel(model)
        self.problem = CasadiIpoptProblem(self.compiled)
        self.options = {**DEFAULT_OPTIONS, **(options or {})}
        self.warm_start = warm_start
        self._last = None

    def solve(self, x0: np.ndarray | None = None, p: np.ndarray | None = None) -> IpoptResult:
        """Solve at the current Param values (or at parameter vector ``p``, in
        :attr:`CompiledModel.params` order); ``x0`` overrides the start point."""
        prob = self.problem
        # a DM built once per solve: converting the ~1e4 parameters on every callback
        # cost 0.4 ms a call
        prob.p = ca.DM(self.compiled.param_values() if p is None else np.asarray(p, dtype=float))
        prob.iterations = 0
        options = dict(self.options)
        if self.warm_start and self._last is not None:
            start = self._last if x0 is None else x0
            options.update({"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
                            "warm_start_mult_bound_push": 1e-9, "mu_init": 1e-9})
        else:
            prob.warm = None
            start = self.compiled.var_values() if x0 is None else x0
        solver = CyIpoptSolver(prob, options=options)
        t0 = time.perf_counter()
        x, info = solver.solve(x0=np.asarray(start, float))
        wall = time.perf_counter() - t0
        code = int(info["status"])
        msg = info["status_msg"]
        msg = msg.decode() if isinstance(msg, bytes) else str(msg)
        status = _STATUS.get(code, "error")
        x = np.asarray(x, float)
        self._last = x if status == "optimal" else None
        self.compiled.load(x)
        return IpoptResult(x=x, status=status, message=msg, iterations=prob.iterations, solve_time=wall,
                           objective=float(info["obj_val"]), multipliers=np.asarray(info["mult_g"]))


def nl_ipopt_available() -> bool:
    """Whether an ``ipopt`` executable is on this machine for Pyomo's NL-file route."""
    try:
        return bool(pyo.SolverFactory("ipopt").available(exception_flag=False))
    except Exception:  # noqa: BLE001 - any failure to find it means "not available"
        return False


def check_nl_safe(model) -> None:
    """Refuse models that Pyomo's NL writer (6.7.3 to 6.10.1) would silently mangle.

    The writer drops the coefficient of a named ``Expression`` that holds a
    fixed Var or a mutable Param valued 0 on its second and later uses
    (IPOPT_NOTES.md).  The formulations here inline every expression; a user's
    model with named Expressions over Params must go through the cyipopt route.
    """
    from pyomo.core.expr.visitor import identify_mutable_parameters, identify_variables
    for e in model.component_data_objects(pyo.Expression, active=True, descend_into=True):
        fixed = [v for v in identify_variables(e.expr, include_fixed=True) if v.fixed]
        if fixed or any(True for _ in identify_mutable_parameters(e.expr)):
            raise FormulationError(
                f"named Expression {e.name} holds a mutable Param or fixed Var: Pyomo's NL writer "
                "silently drops its coefficient on reuse (IPOPT_NOTES.md); use IpoptSession instead")


def solve_nl(model, options: dict | None = None) -> np.ndarray:
    """Solve with ``SolverFactory('ipopt')`` (an AMPL-interface executable), guarded.

    Returns the primal point in :class:`CompiledModel` variable order.  Raises
    :class:`FormulationError` for models the NL writer would mangle, and
    RuntimeError naming the cause when no executable exists or the solve fails.
    """
    check_nl_safe(model)
    if not nl_ipopt_available():
        raise RuntimeError("no ipopt executable on this machine: use IpoptSession (cyipopt), "
                           "which needs only the pip-installed cyipopt-wheels")
    solver = pyo.SolverFactory("ipopt")
    for key, val in {"tol": 1e-8, "bound_relax_factor": 0.0, **(options or {})}.items():
        solver.options[key] = val
    res = solver.solve(model, tee=False, load_solutions=False)
    term = str(res.solver.termination_condition)
    if term != "optimal":
        raise RuntimeError(f"ipopt (NL route) ended with {term}: {res.solver.message}")
    model.solutions.load_from(res)
    return CompiledModel(model).var_values()
