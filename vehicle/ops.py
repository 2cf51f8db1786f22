"""Math-operation namespaces the model equations are written against.

The nonlinear plant and the tire models are written once against an object
with the attributes ``sin, cos, tan, atan, sqrt, if_else``.  Passing
:data:`NUMPY` yields floats (or arrays) for simulation; the reference package
passes a Pyomo namespace and gets algebraic expressions for the NMPC from the
very same functions.  No equation may branch with a Python ``if`` on a state:
``if_else`` is the only conditional.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class MathOps:
    """A namespace of elementary functions for one expression backend."""

    name: str
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    tan: Callable[[Any], Any]
    atan: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    if_else: Callable[[Any, Any, Any], Any]


def _np_if_else(cond, a, b):
    out = np.where(cond, a, b)
    return out.item() if out.ndim == 0 else out


NUMPY = MathOps(
    name="numpy",
    sin=np.sin,
    cos=np.cos,
    tan=np.tan,
    atan=np.arctan,
    sqrt=np.sqrt,
    if_else=_np_if_else,
)

#: Scalar-only namespace: ``math`` functions are several times faster than
#: numpy's on Python floats, which is what the RK4 plant integrates.
SCALAR = MathOps(
    name="scalar",
    sin=math.sin,
    cos=math.cos,
    tan=math.tan,
    atan=math.atan,
    sqrt=math.sqrt,
    if_else=lambda c, a, b: a if c else b,
)
