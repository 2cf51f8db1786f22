"""latstab.realtime: condensed QP of the MPC problem, solved by its solve chain (exact methods, OSQP,
a rescue; set up once).

Never imports ``reference``.
"""
from .condense import Condensed, condense
from .controller import RealtimeMPC, StepResult
from .qp import CondensedQP, QPSolution, build_qp
from .backends import BACKENDS, make_backend, solve_problem
from .chain import SolveChain

__all__ = ["Condensed", "condense", "RealtimeMPC", "StepResult", "CondensedQP", "QPSolution", "build_qp",
           "solve_problem", "BACKENDS", "make_backend", "SolveChain"]
