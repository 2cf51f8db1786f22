"""Translate Pyomo expressions into CasADi SX, for exact sparse derivatives.

Variables map to entries of one SX vector ``x``, mutable Params to entries of
``p`` (so a model built once is re-solved with new parameter values and no
re-translation), fixed Vars and immutable Params to their values.  Shared
subexpressions (the RK4 stages of the NMPC reuse each other) are translated
once: results are memoized by node identity.
"""
from __future__ import annotations

import casadi as ca
from pyomo.core.expr import numeric_expr as ne
from pyomo.core.expr import relational_expr as re_
from pyomo.core.expr.numvalue import native_numeric_types

_UNARY = {
    "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "atan": ca.atan, "asin": ca.asin, "acos": ca.acos,
    "sqrt": ca.sqrt, "exp": ca.exp, "log": ca.log, "log10": ca.log10, "sinh": ca.sinh, "cosh": ca.cosh,
    "tanh": ca.tanh, "abs": ca.fabs,
}


class UnsupportedExpression(TypeError):
    """A Pyomo node the translation does not know."""


class CasadiWalker:
    """Pyomo expression -> CasADi SX over given variable and parameter symbols.

    Parameters
    ----------
    var_index : dict
        ``id(VarData) -> position`` in the SX vector ``x``.
    param_index : dict
        ``id(ParamData) -> position`` in the SX vector ``p``.
    x, p : casadi.SX
        The symbol vectors.
    """

    def __init__(self, var_index: dict, param_index: dict, x: ca.SX, p: ca.SX, hints: dict | None = None):
        self.var_index, self.param_index, self.x, self.p = var_index, param_index, x, p
        self._memo: dict[int, ca.SX] = {}
        self._keep: list = []  # keeps translated nodes alive so their ids stay unique
        #: id(Pyomo expression node) -> (casadi Function, [Pyomo argument expressions], output index): the
        #: node's value as the Function of its arguments (the formulation vouches for the two being equal;
        #: the same Function on the same arguments is called once for all its outputs)
        self.hints = hints or {}
        self._calls: dict = {}

    def __call__(self, expr) -> ca.SX:
        return self._walk(expr)

    def _walk(self, node):
        if type(node) in native_numeric_types:
            return ca.SX(float(node))
        key = id(node)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        hint = self.hints.get(key)
        out = self._translate(node) if hint is None else self._hinted(*hint)
        self._memo[key] = out
        self._keep.append(node)
        return out

    def _hinted(self, fn, args, j):
        call = (id(fn), tuple(id(a) for a in args))
        outs = self._calls.get(call)
        if outs is None:
            outs = self._calls[call] = fn(ca.vertcat(*[self._walk(a) for a in args]))
            self._keep.append(args)
        return outs[j]

    def _translate(self, node):
        if not node.is_expression_type():
            if node.is_variable_type():
                if node.fixed:
                    return ca.SX(float(node.value))
                return self.x[self.var_index[id(node)]]
            if node.is_parameter_type():
                pos = self.param_index.get(id(node))
                return self.p[pos] if pos is not None else ca.SX(float(node.value))
            if node.is_constant() or node.is_fixed():
                return ca.SX(float(node()))
            raise UnsupportedExpression(f"cannot translate {type(node).__name__}: {node}")
        if node.is_named_expression_type():
            return self._walk(node.expr)
        args = [self._walk(a) for a in node.args]
        if isinstance(node, ne.SumExpression):
            total = args[0]
            for a in args[1:]:
                total = total + a
            return total
        if isinstance(node, ne.ProductExpression):
            return args[0] * args[1]
        if isinstance(node, ne.DivisionExpression):
            return args[0] / args[1]
        if isinstance(node, ne.PowExpression):
            return args[0] ** args[1]
        if isinstance(node, ne.NegationExpression):
            return -args[0]
        if isinstance(node, ne.AbsExpression):
            return ca.fabs(args[0])
        if isinstance(node, ne.UnaryFunctionExpression):
            fn = _UNARY.get(node.getname())
            if fn is None:
                raise UnsupportedExpression(f"unary function {node.getname()!r} has no CasADi counterpart here")
            return fn(args[0])
        if isinstance(node, ne.Expr_ifExpression):
            return ca.if_else(args[0], args[1], args[2])
        if isinstance(node, re_.InequalityExpression):
            return ca.lt(args[0], args[1]) if node.strict else ca.le(args[0], args[1])
        if isinstance(node, re_.EqualityExpression):
            return ca.eq(args[0], args[1])
        if isinstance(node, ne.MaxExpression):
            out = args[0]
            for a in args[1:]:
                out = ca.fmax(out, a)
            return out
        if isinstance(node, ne.MinExpression):
            out = args[0]
            for a in args[1:]:
                out = ca.fmin(out, a)
            return out
        raise UnsupportedExpression(f"cannot translate {type(node).__name__}: {node}")
