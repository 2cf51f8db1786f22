"""QP backends for the condensed MPC QP, by name.

* ``osqp``: the solve chain (:class:`realtime.chain.SolveChain`): exact methods first, then OSQP's
  own interface set up once per structure and updated with new values, then a qpOASES rescue.
  This is the realtime path.
* ``casadi-osqp``, ``casadi-qpoases``, ``casadi-hpipm``: the same QP through CasADi's conic
  interface (:mod:`realtime.conic`; the paper built its QP in CasADi), for speed and agreement
  comparisons.  Each keeps one CasADi solver per structure.

All return a :class:`realtime.qp.QPSolution` with a normalized status; no backend prints.
"""
from __future__ import annotations

from .chain import SolveChain
from .conic import CasadiConicBackend
from .qp import QPSolution, build_qp, stabilizing_gain

BACKENDS = ("osqp", "casadi-osqp", "casadi-qpoases", "casadi-hpipm")


def make_backend(name: str, **options):
    """A backend by name (see ``BACKENDS``); options go to its constructor."""
    if name == "osqp":
        return SolveChain(**options)
    if name.startswith("casadi-") and name in BACKENDS:
        return CasadiConicBackend(name.split("-", 1)[1], **options)
    raise ValueError(f"unknown QP backend {name!r}; choose from {BACKENDS}")


def solve_problem(problem, backend: str = "osqp", prestabilize: bool = True, **options) -> QPSolution:
    """Condense and solve one problem with a fresh backend (for cross-checks)."""
    solver = make_backend(backend, **options)
    K = stabilizing_gain(problem) if prestabilize else None
    return solver.solve(build_qp(problem, K=K))
