"""The condensed QP through CasADi's conic interface (osqp, qpoases, hpipm plugins): the paper
built its QP in CasADi; these are for speed and agreement comparisons, and qpOASES is the solve
chain's rescue."""
from __future__ import annotations

import time

import numpy as np

from .osqp_solver import silenced_stdout
from .qp import CondensedQP, QPSolution, unpack


class CasadiConicBackend:
    """The QP through ``casadi.conic`` with a plugin (osqp, qpoases, hpipm)."""

    def __init__(self, plugin: str, tol: float = 1e-9, max_iter: int = 10000):
        self.plugin = plugin
        self.name = f"casadi-{plugin}"
        self.tol, self.max_iter = tol, max_iter
        self._solver = None
        self._structure = None

    def __getstate__(self):
        # a copy or pickle builds its solver again at its first solve
        state = dict(self.__dict__)
        state.update(_solver=None, _structure=None)
        return state

    def _options(self, st) -> dict:
        base = {"error_on_fail": False, "print_time": False}
        if self.plugin == "osqp":
            base["osqp"] = {"verbose": False, "eps_abs": self.tol, "eps_rel": self.tol,
                            "max_iter": self.max_iter, "polish": True}
        elif self.plugin == "qpoases":
            base.update({"printLevel": "none", "nWSR": self.max_iter, "sparse": False})
        elif self.plugin == "hpipm":
            # the condensed QP is one dense stage for HPIPM (all variables are that stage's
            # inputs); without these dimensions CasADi 3.8's HPIPM interface crashes
            base.update({"N": 1, "nx": [0, 0], "nu": [st.n_z, 0], "ng": [st.n_rows, 0]})
            # HPIPM stalls (iteration limit) below 1e-7 residuals on these QPs while its
            # point is already exact to 1e-13 in u: ask for no more than it reaches
            tol = max(self.tol, 1e-7)
            base["hpipm"] = {"iter_max": min(self.max_iter, 1000), "mode": "robust",
                             "res_g_max": tol, "res_b_max": tol, "res_d_max": tol, "res_m_max": tol}
        return base

    def solve(self, qp: CondensedQP, warm_x: np.ndarray | None = None, warm_y: np.ndarray | None = None,
              warm=None) -> QPSolution:
        """Solve ``qp`` (``warm``: a callable returning (warm_x, warm_y), as for :class:`realtime.chain.SolveChain`)."""
        import casadi as ca
        if warm is not None:
            warm_x, warm_y = warm()
        st = qp.structure
        if self._solver is None or self._structure is not st:
            Hs = _sym_sparsity(st)
            As = ca.Sparsity(st.A_pattern.shape[0], st.A_pattern.shape[1],
                             st.A_pattern.indptr.tolist(), st.A_pattern.indices.tolist())
            with silenced_stdout():  # qpOASES prints its licence banner on construction
                self._solver = ca.conic("mpc_qp", self.plugin, {"h": Hs, "a": As}, self._options(st))
            self._structure = st
            self._Hs, self._As = Hs, As
        Hv = ca.DM(self._Hs, _values(qp.H, self._Hs))  # dense views are fine off the realtime path
        Av = ca.DM(self._As, qp.A_values())
        # CasADi wants variable bounds separately; all bounds live in A here
        nz = st.n_z
        big = 1e20
        args = dict(h=Hv, g=qp.g, a=Av, lba=np.maximum(qp.lower, -big), uba=np.minimum(qp.upper, big),
                    lbx=-big * np.ones(nz), ubx=big * np.ones(nz))
        if warm_x is not None:
            args["x0"] = warm_x
        t0 = time.perf_counter()
        with silenced_stdout():
            out = self._solver(**args)
        wall = time.perf_counter() - t0
        stats = self._solver.stats()
        z = np.asarray(out["x"], dtype=float).ravel()
        raw = str(stats.get("return_status", ""))
        status = "optimal" if stats.get("success", False) else _casadi_status(raw)
        if not np.all(np.isfinite(z)):
            z, status = np.zeros(nz), "error"
        u, s = unpack(qp, z)
        iters = int(stats.get("iter_count", stats.get("iter", -1)) or -1)
        return QPSolution(u=u, slack=s, status=status, raw_status=raw, iterations=iters, solve_time=wall,
                          objective=qp.objective(z), z=z)


def _sym_sparsity(st):
    import casadi as ca
    n = st.n_z
    nu = st.N * st.m
    rows, cols = [], []
    for j in range(n):
        if j < nu:
            rows.extend(range(nu))
            cols.extend([j] * nu)
        else:
            rows.append(j)
            cols.append(j)
    return ca.Sparsity.triplet(n, n, rows, cols)


def _values(dense: np.ndarray, sparsity) -> np.ndarray:
    rows = np.asarray(sparsity.row())
    cols = np.repeat(np.arange(sparsity.size2()), np.diff(np.asarray(sparsity.colind())))
    return dense[rows, cols]


def _casadi_status(raw: str) -> str:
    text = raw.lower()
    if "infeas" in text:
        return "infeasible"
    if "max" in text and "iter" in text:
        return "max_iter"
    if "inaccurate" in text:
        return "inaccurate"
    return "error"
