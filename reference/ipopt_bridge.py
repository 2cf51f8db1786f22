"""Real Ipopt for Pyomo models on a pip-only machine (IPOPT_NOTES.md).

Model card
----------
:class:`CompiledModel` reads a Pyomo model once: its unfixed variables, its
mutable Params, the objective and the active constraints.  Each is translated
to CasADi SX (:mod:`reference.casadi_walker`) and differentiated exactly:
gradient, sparse constraint Jacobian, lower triangle of the Lagrangian
Hessian.  :class:`IpoptSession` hands that NLP to a real Ipopt by one of two
routes (:data:`ROUTES`): the Ipopt CasADi's wheel bundles, through
``casadi.nlpsol`` on the same expressions (the default: its MUMPS build solves
the CFTOC's linear systems about 4x faster), or the Ipopt of the
``cyipopt-wheels`` package through cyipopt's own ``Problem``, its callbacks
evaluating through preallocated buffers.  Either way: no ASL, no AMPL
executable, no NL file.

Persistence: the translation and the Ipopt solver are set up once; later
solves read the current values of the mutable Params (or a parameter vector)
and start from the previous primal-dual solution.  Bounds Ipopt sees are fixed at construction, so formulations put
every parameter-dependent bound into a constraint body with constant bounds;
:class:`CompiledModel` refuses a model that does not.

Statuses: ``optimal`` (Ipopt's Solve_Succeeded) only; ``acceptable``,
``infeasible``, ``iteration_limit`` and ``error`` are failures, reported with
Ipopt's own message.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pyomo.environ as pyo
from vehicle.ops import CompiledFunction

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
#: the same statuses as CasADi's nlpsol names them
_CASADI_STATUS = {"Solve_Succeeded": "optimal", "Solved_To_Acceptable_Level": "acceptable",
                  "Infeasible_Problem_Detected": "infeasible", "Maximum_Iterations_Exceeded": "iteration_limit",
                  "Feasible_Point_Found": "acceptable"}
#: Ipopt's own words for CasADi's status names (as cyipopt reports them)
_CASADI_MESSAGE = {
    "Solve_Succeeded": "Algorithm terminated successfully at a locally optimal point, satisfying the "
                       "convergence tolerances",
    "Solved_To_Acceptable_Level": "Algorithm stopped at a point that was converged, not to desired tolerances, "
                                  "but to acceptable tolerances",
    "Infeasible_Problem_Detected": "Algorithm converged to a point of local infeasibility. Problem may be infeasible",
    "Maximum_Iterations_Exceeded": "Maximum number of iterations exceeded",
    "Maximum_CpuTime_Exceeded": "Maximum CPU time exceeded",
    "Search_Direction_Becomes_Too_Small": "Search direction becomes too small",
    "Restoration_Failed": "Restoration phase failed, algorithm doesn't know how to proceed",
    "Error_In_Step_Computation": "An unrecoverable error occurred while Ipopt tried to compute the search direction",
    "Invalid_Number_Detected": "Algorithm received an invalid number (such as NaN or Inf) from the NLP",
}

#: How Ipopt is reached: ``"casadi"``, the Ipopt CasADi's wheel bundles (3.14.19, MUMPS 5.8.2), by
#: ``casadi.nlpsol`` on the translated functions; ``"cyipopt"``, the Ipopt of ``cyipopt-wheels``
#: (3.14.11, MUMPS 5.5.1) through cyipopt's ``Problem``.  Same NLP, same options, same iterations;
#: the CasADi build's linear solves are about 4x faster on the CFTOC (BENCHMARKS.md), so it is the
#: default.  ``$LATSTAB_IPOPT_ROUTE`` or the ``route`` argument picks one.
ROUTES = ("casadi", "cyipopt")
DEFAULT_ROUTE = "casadi"
ROUTE_SWITCH = "LATSTAB_IPOPT_ROUTE"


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
    #: (z_L, z_U): the multipliers of the variables' lower and upper bounds
    bound_multipliers: tuple = (None, None)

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
    hints : dict, optional
        ``id(expression node) -> (casadi Function, argument expressions, output index)``: subexpressions the
        formulation also has as a CasADi Function of (some of) their arguments, translated by calling it
        (:class:`reference.casadi_walker.CasadiWalker`) instead of node by node.
    """

    def __init__(self, model, hints: dict | None = None):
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
                            {id(q): i for i, q in enumerate(self.params)}, x, p, hints)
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
        #: the NLP as CasADi expressions (x, p, f, g): what ``latstab bench reference`` hands
        #: ``casadi.nlpsol`` to time the same NLP without this bridge
        self.expressions = (x, p, f, g)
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


class _Callbacks:
    """cyipopt's problem callbacks over a :class:`CompiledModel`: each CasADi function is evaluated
    through preallocated buffers (no DM built per call), at the parameter vector ``p`` of the solve."""

    def __init__(self, compiled: CompiledModel):
        self.c = compiled
        fns = (compiled.f, compiled.grad, compiled.g, compiled.jac, compiled.hess)
        self._f, self._grad, self._g, self._jac, self._hess = (CompiledFunction(fn, "vm") for fn in fns)
        self.p = compiled.param_values()
        self.iterations = 0

    def objective(self, x):
        return float(self._f(x, self.p)[0][0])

    def gradient(self, x):
        return self._grad(x, self.p)[0]

    def constraints(self, x):
        return self._g(x, self.p)[0]

    def jacobianstructure(self):
        return self.c.jac_structure

    def jacobian(self, x):
        return self._jac(x, self.p)[0]

    def hessianstructure(self):
        return self.c.hess_structure

    def hessian(self, x, lagrange, obj_factor):
        return self._hess(x, self.p, lagrange, obj_factor)[0]

    def intermediate(self, alg_mod, iter_count, *args):
        self.iterations = iter_count
        return True


#: Ipopt's options for a warm start from the previous primal-dual point, and their cold values
WARM = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9,
        "mu_init": 1e-9}
COLD = {"warm_start_init_point": "no", "mu_init": 0.1}


class IpoptSession:
    """A persistent Ipopt solve of one compiled Pyomo model, by either route of :data:`ROUTES`.

    Parameters
    ----------
    model : pyomo ConcreteModel
        Built once; its mutable Params may change between solves.
    options : dict, optional
        Ipopt options on top of :data:`DEFAULT_OPTIONS` (tol 1e-8, mumps).
    warm_start : bool
        Start each solve from the previous primal-dual solution (its multipliers included).
    route : str, optional
        ``"casadi"`` or ``"cyipopt"`` (:data:`ROUTES`; default ``$LATSTAB_IPOPT_ROUTE``, else
        :data:`DEFAULT_ROUTE`).
    hints : dict, optional
        Subexpressions to translate as CasADi Functions (:class:`CompiledModel`).
    """

    def __init__(self, model, options: dict | None = None, warm_start: bool = True, route: str | None = None,
                 hints: dict | None = None):
        self.route = route or os.environ.get(ROUTE_SWITCH, DEFAULT_ROUTE)
        if self.route not in ROUTES:
            raise ValueError(f"Ipopt route must be one of {ROUTES} (argument or ${ROUTE_SWITCH}), got {self.route!r}")
        self.compiled = CompiledModel(model, hints)
        c = self.compiled
        self.options = {**DEFAULT_OPTIONS, **(options or {})}
        self.warm_start = warm_start
        self._last = None
        self.callbacks = _Callbacks(c)
        self._nlp = None
        self._nlpsol = {}
        if self.route == "cyipopt":
            import cyipopt
            self._nlp = cyipopt.Problem(n=c.n, m=c.m, problem_obj=self.callbacks, lb=c.x_lb, ub=c.x_ub,
                                        cl=c.g_lb, cu=c.g_ub)
            for k, v in self.options.items():
                self._nlp.add_option(k, v)

    def _options(self, warm: bool) -> dict:
        out = dict(self.options)
        for k, v in (WARM if warm else COLD).items():
            out[k] = v if warm or k not in self.options else self.options[k]
        return out

    def solve(self, x0: np.ndarray | None = None, p: np.ndarray | None = None, warm=None) -> IpoptResult:
        """Solve at the current Param values (or at parameter vector ``p``, in
        :attr:`CompiledModel.params` order); ``x0`` overrides the start point.  ``warm`` = (x, lam_g, z_L,
        z_U) is a primal-dual start of the caller's (a shifted previous solution) instead of the last
        solution's."""
        cb = self.callbacks
        cb.p = np.ascontiguousarray(self.compiled.param_values() if p is None else p, dtype=float)
        cb.iterations = 0
        if warm is not None:
            x_w, lam, zl, zu = warm
            start = x_w if x0 is None else x0
            multipliers = {"lagrange": np.asarray(lam, float), "zl": np.asarray(zl, float), "zu": np.asarray(zu, float)}
        elif self.warm_start and self._last is not None:
            x_prev, lam, zl, zu = self._last
            start = x_prev if x0 is None else x0
            multipliers = {"lagrange": lam, "zl": zl, "zu": zu}
        else:
            start = self.compiled.var_values() if x0 is None else x0
            multipliers = None
        warm = multipliers is not None
        start = np.asarray(start, float)
        #: what this solve started from (x0, p, the warm multipliers or None), for benchmarks
        self.last_start = (start.copy(), cb.p.copy(), multipliers)
        if self.route == "cyipopt":
            for k, v in self._options(warm).items():
                if k in WARM:
                    self._nlp.add_option(k, v)
            t0 = time.perf_counter()
            x, info = self._nlp.solve(start, **(multipliers or {}))
            wall = time.perf_counter() - t0
            code = int(info["status"])
            msg = info["status_msg"]
            msg = msg.decode() if isinstance(msg, bytes) else str(msg)
            status, iterations = _STATUS.get(code, "error"), cb.iterations
            x, obj = np.asarray(x, float), float(info["obj_val"])
            lam, zl, zu = (np.asarray(info[k]) for k in ("mult_g", "mult_x_L", "mult_x_U"))
        else:
            x, lam, zl, zu, obj, status, msg, iterations, wall = self._solve_casadi(start, cb.p, warm, multipliers)
        self._last = (x, lam, zl, zu) if status == "optimal" else None
        self.compiled.load(x)
        return IpoptResult(x=x, status=status, message=msg, iterations=iterations, solve_time=wall,
                           objective=obj, multipliers=lam, bound_multipliers=(zl, zu))

    def _solve_casadi(self, start, p, warm: bool, multipliers):
        """The same NLP by CasADi's own Ipopt (``casadi.nlpsol``), one solver per warm/cold options."""
        import casadi as ca
        solver = self._nlpsol.get(warm)
        if solver is None:
            x, pp, f, g = self.compiled.expressions
            opts = {k: v for k, v in self._options(warm).items() if k != "sb"}
            opts["sb"] = "yes"
            solver = self._nlpsol[warm] = ca.nlpsol("latstab_reference", "ipopt", {"x": x, "p": pp, "f": f, "g": g},
                                                    {"ipopt": opts, "print_time": False, "error_on_fail": False})
        c = self.compiled
        args = dict(x0=start, p=p, lbx=c.x_lb, ubx=c.x_ub, lbg=c.g_lb, ubg=c.g_ub)
        if multipliers is not None:
            args.update(lam_g0=multipliers["lagrange"], lam_x0=multipliers["zu"] - multipliers["zl"])
        t0 = time.perf_counter()
        out = solver(**args)
        wall = time.perf_counter() - t0
        stats = solver.stats()
        raw = str(stats.get("return_status", ""))
        status = _CASADI_STATUS.get(raw, "error")
        raw = f"{_CASADI_MESSAGE[raw]} ({raw})" if raw in _CASADI_MESSAGE else raw
        lam_x = np.asarray(out["lam_x"], float).ravel()
        x = np.asarray(out["x"], float).ravel()
        return (x, np.asarray(out["lam_g"], float).ravel(), np.maximum(-lam_x, 0.0), np.maximum(lam_x, 0.0),
                float(out["f"]), status, raw, int(stats.get("iter_count", 0)), wall)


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
