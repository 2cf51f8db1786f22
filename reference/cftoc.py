"""The paper's CFTOC as a sparse Pyomo model (paper Section III; MODEL_NOTES 4).

Model card
----------
Variables: states x[k, i] (k = 0..N), decisions u[k, l] (k = 0..N-1), slacks
s[k, c] >= 0 on the state constraints of stages 1..N.  Mutable Params carry
every number of a :class:`vehicle.problem.MPCProblem` (stage matrices, affine
terms, x0, references, weights, bounds), so one model is built per shape and
re-solved each MPC step.

    min  sum_{k=1}^{N-1} (x_k - xr_k)' Q (x_k - xr_k) + (x_N - xr_N)' P (x_N - xr_N)
         + sum_k u_k' R u_k + sum_k (rho . s_k + rho2 . s_k^2)
    s.t. x_0 = x0,  x_{k+1} = A_k x_k + B_k u_k + c_k,  u_lb <= u_k <= u_ub,
         H x_{k+1} - s_k <= h_ub,  H x_{k+1} + s_k >= h_lb

Nothing here is shared with ``realtime``: no condensing, its own statement of
the same problem.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyomo.environ as pyo

from .ipopt_bridge import IpoptSession


@dataclass
class ReferenceSolution:
    """Optimal trajectory of one reference solve.

    Attributes
    ----------
    u : ndarray (N, m)
        Decisions (increments of the active actuators).
    x : ndarray (N+1, n)
        States; for the NMPC the nonlinear model's states (see ``states``).
    slack : ndarray (N, c)
        State-constraint slacks, physical units.
    cost : float
        Objective value.
    status, message : str
        Normalized Ipopt status and Ipopt's message.
    iterations : int
    solve_time : float
        Ipopt wall time [s].
    states : tuple
        Names of the columns of ``x``.
    """

    u: np.ndarray
    x: np.ndarray
    slack: np.ndarray
    cost: float
    status: str
    message: str
    iterations: int
    solve_time: float
    states: tuple = ()
    #: the plan's defect (the NMPC's: reference.nmpc.plan_defect); NaN where not measured
    defect: float = float("nan")
    #: the NMPC's transcription grid that gave the plan, "elements x points" per sample ("rk4 x substeps")
    grid: str = ""

    @property
    def ok(self) -> bool:
        """True only when Ipopt reported Solve_Succeeded."""
        return self.status == "optimal"


def _set(param, array):
    """Write a numpy array into an indexed mutable Param (index = array position)."""
    arr = np.asarray(array, dtype=float)
    param.store_values({idx: float(v) for idx, v in np.ndenumerate(arr)} if arr.ndim > 1
                       else {i: float(v) for i, v in enumerate(arr)})


def _rho2(problem) -> np.ndarray:
    """Quadratic slack weights (zeros when the problem has none)."""
    c = len(problem.constraint_names)
    return np.zeros(c) if problem.rho_quadratic is None else np.asarray(problem.rho_quadratic, float)


def build_cftoc_model(N: int, n: int, m: int, c: int, problem_dense_weights: bool = True) -> pyo.ConcreteModel:
    """The sparse CFTOC for a shape (N stages, n states, m decisions, c state constraints).

    ``problem_dense_weights=False`` keeps only the diagonal of Q and P (smaller
    model; valid when the weights are diagonal, as the paper's are).
    """
    M = pyo.ConcreteModel(name="cftoc")
    K, S, L, C = range(N), range(n), range(m), range(c)
    z = dict(initialize=0.0, mutable=True)
    M.A = pyo.Param(K, S, S, **z)
    M.B = pyo.Param(K, S, L, **z)
    M.c = pyo.Param(K, S, **z)
    M.x0 = pyo.Param(S, **z)
    M.xr = pyo.Param(K, S, **z)
    M.Q = pyo.Param(S, S, **z)
    M.P = pyo.Param(S, S, **z)
    M.R = pyo.Param(L, L, **z)
    M.u_lb = pyo.Param(L, **z)
    M.u_ub = pyo.Param(L, **z)
    M.H = pyo.Param(C, S, **z)
    M.h_lb = pyo.Param(C, **z)
    M.h_ub = pyo.Param(C, **z)
    M.rho = pyo.Param(C, **z)
    M.rho2 = pyo.Param(C, **z)
    M.x = pyo.Var(range(N + 1), S, initialize=0.0)
    M.u = pyo.Var(K, L, initialize=0.0)
    M.s = pyo.Var(K, C, initialize=0.0, bounds=(0.0, None))

    M.initial = pyo.Constraint(S, rule=lambda M, i: M.x[0, i] - M.x0[i] == 0)
    M.dynamics = pyo.Constraint(K, S, rule=lambda M, k, i: M.x[k + 1, i] == sum(M.A[k, i, j] * M.x[k, j] for j in S)
                                + sum(M.B[k, i, l] * M.u[k, l] for l in L) + M.c[k, i])
    M.u_low = pyo.Constraint(K, L, rule=lambda M, k, l: M.u[k, l] - M.u_lb[l] >= 0)
    M.u_high = pyo.Constraint(K, L, rule=lambda M, k, l: M.u[k, l] - M.u_ub[l] <= 0)

    def h(M, k, ci):
        return sum(M.H[ci, i] * M.x[k + 1, i] for i in S)

    M.h_high = pyo.Constraint(K, C, rule=lambda M, k, ci: h(M, k, ci) - M.s[k, ci] - M.h_ub[ci] <= 0)
    M.h_low = pyo.Constraint(K, C, rule=lambda M, k, ci: h(M, k, ci) + M.s[k, ci] - M.h_lb[ci] >= 0)

    terms = []
    for k in K:
        W = M.P if k == N - 1 else M.Q
        e = [M.x[k + 1, i] - M.xr[k, i] for i in S]
        terms += [W[i, j] * e[i] * e[j] for i in S for j in S if i == j or problem_dense_weights]
        terms += [M.R[a, b] * M.u[k, a] * M.u[k, b] for a in L for b in L]
        terms += [M.rho[ci] * M.s[k, ci] + M.rho2[ci] * M.s[k, ci] ** 2 for ci in C]
    M.cost = pyo.Objective(expr=pyo.quicksum(terms))
    return M


class CFTOC:
    """Persistent Pyomo/Ipopt solver of :class:`vehicle.problem.MPCProblem` instances.

    Parameters
    ----------
    options : dict, optional
        Ipopt options (tol default 1e-8, max_iter, mumps settings ...).
    warm_start : bool
        Start each solve from the previous solution.  Off by default: on the
        EV's CFTOC a start from the previous (shifted-by-nothing) optimum,
        which sits on its active bounds, took Ipopt 70-200 iterations where a
        cold start takes 16-20 (measured in the cross-check).
    route : str, optional
        How Ipopt is reached (:data:`reference.ipopt_bridge.ROUTES`; default the bridge's).
    """

    #: The CFTOC is a QP: Ipopt need not re-evaluate its derivatives (about 15 % faster).
    QP_OPTIONS = {"hessian_constant": "yes", "jac_c_constant": "yes", "jac_d_constant": "yes"}

    def __init__(self, options: dict | None = None, warm_start: bool = False, route: str | None = None):
        self.options, self.warm_start = {**self.QP_OPTIONS, **(options or {})}, warm_start
        self.route = route          # the Ipopt route (reference.ipopt_bridge.ROUTES; None: the default)
        self.model = None
        self.session = None
        self._shape = None
        self._diagonal = False

    #: Param components in model order; the compiled parameter vector is their
    #: C-order ravel concatenated (checked against Pyomo's order in the tests).
    PARAMS = ("A", "B", "c", "x0", "xr", "Q", "P", "R", "u_lb", "u_ub", "H", "h_lb", "h_ub", "rho", "rho2")

    def parameter_vector(self, problem) -> np.ndarray:
        """All of a problem's numbers in the order of the model's mutable Params."""
        c = len(problem.constraint_names)
        parts = [problem.A, problem.B, problem.affine(), problem.x0, problem.x_ref, problem.Q, problem.P,
                 problem.R, problem.u_lb, problem.u_ub]
        parts += [problem.H, problem.h_lb, problem.h_ub, problem.rho, _rho2(problem)] if c else []
        return np.concatenate([np.asarray(a, float).ravel() for a in parts])

    def sync_model(self) -> None:
        """Write the last loaded problem into the Pyomo Params (for inspecting the model)."""
        self.session.compiled.store_params(self._p)

    def load_params(self, problem) -> None:
        """Write a problem's numbers into the model's Params (the slow, Pyomo-side path)."""
        self._ensure_model(problem)
        M = self.model
        _set(M.A, problem.A)
        _set(M.B, problem.B)
        _set(M.c, problem.affine())
        _set(M.x0, problem.x0)
        _set(M.xr, problem.x_ref)
        _set(M.Q, problem.Q)
        _set(M.P, problem.P)
        _set(M.R, problem.R)
        _set(M.u_lb, problem.u_lb)
        _set(M.u_ub, problem.u_ub)
        if self._shape[3]:
            _set(M.H, problem.H)
            _set(M.h_lb, problem.h_lb)
            _set(M.h_ub, problem.h_ub)
            _set(M.rho, problem.rho)
            _set(M.rho2, _rho2(problem))

    def _ensure_model(self, problem) -> None:
        shape = (problem.N, problem.n, problem.m, len(problem.constraint_names))
        diagonal = bool(np.all(problem.Q == np.diag(np.diag(problem.Q)))
                        and np.all(problem.P == np.diag(np.diag(problem.P))))
        if shape != self._shape or (self._diagonal and not diagonal):
            self.model = build_cftoc_model(*shape, problem_dense_weights=not diagonal)
            self._diagonal = diagonal
            self._shape = shape
            self.session = IpoptSession(self.model, self.options, self.warm_start, route=self.route)

    def solve(self, problem) -> ReferenceSolution:
        """Solve one MPC problem with Ipopt; the result carries Ipopt's status and message.

        The problem's numbers go straight into the compiled parameter vector;
        :meth:`sync_model` copies them into the Pyomo Params when wanted.
        """
        self._ensure_model(problem)
        self._p = self.parameter_vector(problem)
        res = self.session.solve(p=self._p)
        N, n, m, c = self._shape
        sol = dict(zip((id(v) for v in self.session.compiled.variables), res.x))
        M = self.model
        u = np.array([[sol[id(M.u[k, l])] for l in range(m)] for k in range(N)])
        x = np.array([[sol[id(M.x[k, i])] for i in range(n)] for k in range(N + 1)])
        s = np.array([[sol[id(M.s[k, ci])] for ci in range(c)] for k in range(N)]).reshape(N, c)
        return ReferenceSolution(u=u, x=x, slack=np.maximum(s, 0.0), cost=res.objective, status=res.status,
                                 message=res.message, iterations=res.iterations, solve_time=res.solve_time,
                                 states=problem.states)


def solve_rebuilding(problem, options: dict | None = None) -> ReferenceSolution:
    """Build a fresh Pyomo model and Ipopt session and solve (what the authors did each step)."""
    return CFTOC(options, warm_start=False).solve(problem)
