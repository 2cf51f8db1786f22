"""latstab.reference: Pyomo formulations solved by real Ipopt (the ground truth).

Never imports ``realtime``.
"""
from .ipopt_bridge import CompiledModel, FormulationError, IpoptResult, IpoptSession

__all__ = ["CompiledModel", "FormulationError", "IpoptResult", "IpoptSession"]
