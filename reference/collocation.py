"""Radau IIA collocation of an ODE in a Pyomo model, and the same equations solved forward.

Model card
----------
:func:`collocate` discretizes ``x(t)`` over a ``pyomo.dae`` ContinuousSet with
the kept library's ``LAGRANGE-RADAU`` scheme (``ncp`` collocation points per
finite element, the last at the element's end), then writes the collocation
condition with the derivative eliminated:

    (1/h) sum_l D[j, l] x(t_l) = f(x(t_j), t_j),   j = 1..ncp,

where ``D`` is the derivative matrix pyomo.dae's discretization equations hold
(l = 0 is the element's start).  The derivative variables of ``pyomo.dae``
are then fixed and its discretization equations deactivated, so the NLP's
unknowns are the states at the collocation points only and each constraint is
one evaluation of ``f`` (a smaller KKT system for Ipopt; BENCHMARKS.md).

Radau IIA with ``s`` points is L-stable and of order 2s - 1 at the element
ends (stage order s): stiff modes such as an electric car's wheel spin (poles
near -500 1/s) need no small elements.

:func:`radau` gives the nodes and ``D``; :class:`ForwardRadau` solves the
same equations element by element (Newton, through CasADi's rootfinder) for a
given input sequence: the states a start point of the NLP needs to satisfy its
collocation constraints exactly.
"""
from __future__ import annotations

import numpy as np
import pyomo.environ as pyo


def radau(ncp: int) -> tuple[np.ndarray, np.ndarray]:
    """Radau IIA nodes on [0, 1] with the element start: tau (ncp + 1,) = 0, c_1..c_ncp (c_ncp = 1), and the
    derivative matrix D (ncp, ncp + 1): x'(c_j h) = (1/h) sum_l D[j, l] x(tau_l) for the interpolating polynomial."""
    if int(ncp) < 1:
        raise ValueError(f"ncp must be >= 1, got {ncp}")
    s = int(ncp)
    from numpy.polynomial import legendre as L
    # the Radau IIA nodes are the roots of P_s(2c - 1) - P_{s-1}(2c - 1)
    coef = np.zeros(s + 1)
    coef[s], coef[s - 1] = 1.0, -1.0
    c = np.sort((L.legroots(coef) + 1.0) / 2.0)
    c[-1] = 1.0
    tau = np.concatenate([[0.0], c])
    D = np.zeros((s, s + 1))
    for l in range(s + 1):                  # the derivative of the l-th Lagrange polynomial at each c_j
        others = np.delete(tau, l)
        poly = np.poly1d(others, r=True) / np.prod(tau[l] - others)
        D[:, l] = poly.deriv()(c)
    return tau, D


def radau_weights(ncp: int) -> np.ndarray:
    """The Radau IIA quadrature weights b_j (ncp,): the integral over [0, 1] of each collocation node's Lagrange
    polynomial (they sum to 1)."""
    _, D = radau(ncp)
    c = radau(ncp)[0][1:]
    b = np.zeros(len(c))
    for j in range(len(c)):
        others = np.delete(c, j)
        poly = np.poly1d(others, r=True) / np.prod(c[j] - others)
        integral = poly.integ()
        b[j] = integral(1.0) - integral(0.0)
    return b


def collocate(model, time_set, states, rhs, ncp: int, name: str = "collocation", exact=None):
    """Transcribe x' = f over ``time_set`` (a pyomo.dae ContinuousSet) by Radau IIA collocation.

    Parameters
    ----------
    model : pyomo ConcreteModel
    time_set : ContinuousSet
        Initialized with the finite elements' boundaries (any lengths); pyomo.dae adds ``ncp`` points to each.
    states : Var indexed by (time_set, state index)
    rhs : callable
        ``rhs(t, time) -> sequence`` of the state derivatives' expressions at collocation point t (the set's
        member, to index ``states`` with) whose exact time is ``time`` (called once per point).  pyomo.dae
        rounds the points it adds to 6 decimals; ``time`` is the Radau node itself.
    ncp : int
        Collocation points per element.
    name : str
        The constraint component added: ``name[t, i]`` for every point t after the first, stated times the
        element's length h, ``sum_l D[j, l] x(t_l) - h f(x(t_j)) = 0``, so that its multiplier is the costate
        times the Radau weight whatever the element's length.
    exact : callable, optional
        ``exact(t, t0, elapsed) -> {state index: expression}``: states whose solution over the element is
        known in closed form (a linear lag under a held input), as expressions of x(t) in the element's
        start value ``states[t0, i]``, ``elapsed`` (exact) after it; their rows read
        ``h (x(t) - expression) = 0`` instead of the collocation condition (their derivatives in ``rhs``
        are then not used).

    Returns
    -------
    keys : list
        The set's members, sorted (the first is the set's start): what ``states`` is indexed by.
    times : list of float
        Their exact times (element start plus the Radau node times the element's length).
    """
    from pyomo.dae import DerivativeVar
    if states.dim() != 2:
        raise ValueError("states must be indexed by (time, state)")
    index = list(list(states.index_set().subsets())[1])
    bounds = sorted(float(t) for t in time_set)
    deriv = DerivativeVar(states, wrt=time_set)
    model.add_component(f"{name}_derivative", deriv)
    pyo.TransformationFactory("dae.collocation").apply_to(model, wrt=time_set, nfe=len(bounds) - 1, ncp=int(ncp),
                                                          scheme="LAGRANGE-RADAU")
    disc = model.component(f"{name}_derivative_disc_eq")
    points = [float(t) for t in sorted(time_set)]
    made = points[::int(ncp)]
    if len(made) != len(bounds) or max(abs(a - b) for a, b in zip(made, bounds)) > 1e-6 * max(1.0, bounds[-1]):
        raise ValueError(f"pyomo.dae did not keep the elements {bounds}: its points are {points}")
    ncp = int(ncp)
    nodes = radau(ncp)[0]
    h = {t: bounds[(j - 1) // ncp + 1] - bounds[(j - 1) // ncp] for j, t in enumerate(points) if j}
    start = {t: points[((j - 1) // ncp) * ncp] for j, t in enumerate(points) if j}       # element start
    time = {t: (bounds[(j - 1) // ncp] + nodes[(j - 1) % ncp + 1] * h[t] if j else bounds[0])
            for j, t in enumerate(points)}
    time.update({t: float(t) for t in points[::ncp]})                                   # the bounds, as given
    if max(abs(time[t] - float(t)) for t in points) > 1e-5 * max(1.0, bounds[-1]):
        raise ValueError(f"pyomo.dae's points {points} are not the Radau nodes of the elements {bounds}")
    # each discretization equation reads deriv[t, i] == (1/h) sum D x: its right side replaces the derivative
    discretized = {}
    for key, con in disc.items():
        lhs, right = con.expr.args
        if lhs is not deriv[key]:
            raise RuntimeError(f"unexpected pyomo.dae discretization equation {con.name}")
        discretized[key] = right
    memo, closed = {}, {}

    def rule(m, t, i):
        if t == points[0]:
            return pyo.Constraint.Skip
        if exact is not None and t not in closed:
            closed[t] = exact(t, start[t], time[t] - time[start[t]])
        if exact is not None and i in closed[t]:
            return h[t] * (states[t, i] - closed[t][i]) == 0
        if t not in memo:
            memo[t] = list(rhs(t, time[t]))
        return h[t] * (discretized[t, i] - memo[t][index.index(i)]) == 0
    model.add_component(name, pyo.Constraint(time_set, index, rule=rule))
    disc.deactivate()
    for v in deriv.values():     # no longer in any active constraint: not an NLP variable
        v.fix(0.0)
    return points, [time[t] for t in points]


class ForwardRadau:
    """The Radau IIA collocation equations solved forward, one element at a time.

    Parameters
    ----------
    f : casadi.Function
        (x (n), q (np)) -> x' (n): the ODE with its held inputs ``q``.
    ncp : int
        Collocation points per element.
    exact : sequence of (state index, input index, time constant), optional
        Linear lags x_i' = (q_a - x_i) / T solved in closed form, as :func:`collocate`'s ``exact`` rows.
    """

    def __init__(self, f, ncp: int, exact=()):
        import casadi as ca
        self.ncp = int(ncp)
        tau, D = radau(self.ncp)
        n, nq = f.nnz_in(0), f.nnz_in(1)
        self.n = n
        X = ca.SX.sym("X", n, self.ncp)
        x0, q, h = ca.SX.sym("x0", n), ca.SX.sym("q", nq), ca.SX.sym("h")
        cols = [x0] + [X[:, j] for j in range(self.ncp)]
        lags = {int(i): (int(a), float(T)) for i, a, T in exact}
        res = []
        for j in range(self.ncp):
            slope = sum(D[j, l] * cols[l] for l in range(self.ncp + 1))
            r = slope - h * f(X[:, j], q)
            rows = []
            for i in range(n):
                if i in lags:
                    a, T = lags[i]
                    rows.append(h * (X[i, j] - (q[a] + (x0[i] - q[a]) * ca.exp(-tau[j + 1] * h / T))))
                else:
                    rows.append(r[i])
            res.append(ca.vertcat(*rows))
        g = ca.Function("radau_residual", [ca.reshape(X, -1, 1), ca.vertcat(x0, q, h)], [ca.vertcat(*res)])
        self._solve = ca.rootfinder("radau_element", "newton", g, {"abstol": 1e-12, "max_iter": 30,
                                                                    "error_on_fail": False})

    def element(self, x0: np.ndarray, q: np.ndarray, h: float) -> np.ndarray:
        """The states at the element's collocation points (ncp, n) from x0 with inputs q over length h."""
        guess = np.tile(np.asarray(x0, float), self.ncp)
        out = np.asarray(self._solve(guess, np.concatenate([x0, q, [h]])), float).ravel()
        return out.reshape(self.ncp, self.n)

    def run(self, x0: np.ndarray, qs, lengths) -> np.ndarray:
        """The states at every point (1 + len(qs) ncp, n) from x0, element e of length lengths[e] held at
        inputs qs[e]."""
        x = np.asarray(x0, float)
        out = [x]
        for q, h in zip(qs, lengths):
            pts = self.element(x, np.asarray(q, float), float(h))
            if not np.isfinite(pts).all():
                pts = np.tile(x, (self.ncp, 1))        # Newton failed: hold the state (a start, not an answer)
            out.extend(pts)
            x = pts[-1]
        return np.array(out)

