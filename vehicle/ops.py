"""Math-operation namespaces the model equations are written against.

The nonlinear plant and the tire models are written once against an object
with the attributes ``sin, cos, tan, atan, sqrt, if_else``.  Passing
:data:`NUMPY` yields floats (or arrays) for simulation; the reference package
passes a Pyomo namespace and gets algebraic expressions for the NMPC from the
very same functions.  No equation may branch with a Python ``if`` on a state:
``if_else`` is the only conditional.
"""
from __future__ import annotations

import hashlib
import math
import os
import platform
import shutil
import subprocess
import sysconfig
import tempfile
from dataclasses import dataclass
from pathlib import Path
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


# --------------------------------------------------------------------------------------------
# CasADi: the same equations as one compiled function (the plant's step, its Jacobians)
# --------------------------------------------------------------------------------------------
# This module is the one place in ``vehicle`` that touches CasADi, and only as an expression and
# derivative engine: symbols go through the equations written against :class:`MathOps`, and the
# resulting expression graph is generated as C, compiled once per source into the cache directory
# and loaded back (CasADi's virtual machine runs it where no C compiler exists).

#: set to "0" to run CasADi functions in CasADi's virtual machine instead of compiled C
JIT_SWITCH = "LATSTAB_JIT"
#: flags for generated model code
CFLAGS = ("-O1", "-fPIC", "-shared")


def cache_dir():
    """Where compiled code is kept: ``$LATSTAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/latstab``, else
    ``~/.cache/latstab``."""
    if os.environ.get("LATSTAB_CACHE_DIR"):
        return Path(os.environ["LATSTAB_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "latstab"


def c_compiler() -> str | None:
    """The C compiler's path ($CC, Python's own, cc or gcc), or None."""
    for cand in (os.environ.get("CC"), (sysconfig.get_config_var("CC") or "").split(" ")[0], "cc", "gcc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def build_shared(source, target, flags=("-O2", "-fPIC", "-shared")) -> None:
    """Compile C ``source`` into the shared library ``target`` (written under a temporary name and
    renamed, so concurrent processes never load a half-written file); RuntimeError on failure."""
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC, or install gcc)")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    cmd = [cc, *flags, "-o", tmp, str(source)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise RuntimeError(f"compiling {source} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")
    os.replace(tmp, target)


def casadi_ops() -> MathOps:
    """The namespace on CasADi SX symbols (``if_else`` is CasADi's, so no branch is taken on a symbol)."""
    import casadi as ca
    return MathOps(name="casadi", sin=ca.sin, cos=ca.cos, tan=ca.tan, atan=ca.atan, sqrt=ca.sqrt,
                   if_else=lambda c, a, b: ca.if_else(c, a, b))


class CompiledFunction:
    """A CasADi function of dense real vectors, evaluated through preallocated buffers.

    Calling it with arrays (or floats) returns its outputs as new 1-D arrays.  ``engine`` says what
    runs it: ``"c"`` (generated C, compiled) or ``"vm"`` (CasADi's virtual machine).
    """

    def __init__(self, fn, engine: str):
        self.fn, self.engine = fn, engine
        self.sizes_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.sizes_out = [fn.nnz_out(i) for i in range(fn.n_out())]
        self._in = [np.zeros(n) for n in self.sizes_in]
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        self._out = [np.zeros(n) for n in self.sizes_out]
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.fn.name()} takes {len(self._in)} inputs, got {len(args)}")
        for dst, a in zip(self._in, args):
            dst[:] = a
        self._eval()
        return [o.copy() for o in self._out]


def symbolic_function(name: str, build: Callable, sizes: tuple[int, ...], fold: int = 1):
    """A CasADi Function from ``build(*symbols) -> list of outputs`` on SX vectors of ``sizes``.

    Each symbol is passed as a list of scalar SX entries, and each output is a list of scalar
    expressions (or numbers).  With ``fold = n`` the function is applied n times, its first output
    feeding its first input (the rest held): the substeps of an integrator.
    """
    import casadi as ca
    syms = [ca.SX.sym(f"i{k}", n) for k, n in enumerate(sizes)]
    outs = build(*[[s[j] for j in range(s.numel())] for s in syms])
    f = ca.Function(name if fold == 1 else name + "_1", syms, [ca.vertcat(*[ca.SX(v) if not isinstance(v, ca.SX)
                                                                             else v for v in o]) for o in outs])
    if fold > 1:
        mx = [ca.MX.sym(f"i{k}", n) for k, n in enumerate(sizes)]
        f = ca.Function(name, mx, [f.fold(fold)(*mx)])
    return f


def compile_function(fn, use_c: bool | None = None) -> CompiledFunction:
    """Generate C for a CasADi Function, compile it once per source into :func:`cache_dir` and load
    it; the virtual machine runs ``fn`` where there is no compiler, the build fails, ``use_c`` is
    False or ``$LATSTAB_JIT`` is ``0``."""
    import casadi as ca
    if use_c is None:
        use_c = os.environ.get(JIT_SWITCH, "1") != "0" and c_compiler() is not None
    if not use_c:
        return CompiledFunction(fn, "vm")
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        gen.add(fn)
        src = Path(tmp) / f"{fn.name()}.c"
        gen.generate(str(src.parent) + os.sep)
        code = src.read_bytes()
        digest = hashlib.sha256(code + " ".join(CFLAGS).encode() + ca.__version__.encode()).hexdigest()[:20]
        target = cache_dir() / f"model-{fn.name()}-{digest}-{platform.machine()}.so"
        if not target.exists():
            try:
                build_shared(src, target, CFLAGS)
            except RuntimeError:
                return CompiledFunction(fn, "vm")
    return CompiledFunction(ca.external(fn.name(), str(target)), "c")


def symbolic_jacobian(name: str, build: Callable, sizes: tuple[int, ...], wrt: tuple[int, ...]):
    """A CasADi Function (inputs) -> (f, df/d input k for k in ``wrt``) by algorithmic
    differentiation of ``build(*symbols) -> list of scalar outputs`` (see :func:`symbolic_function`);
    each Jacobian is dense, row-major flattened (len(f) x sizes[k])."""
    import casadi as ca
    syms = [ca.SX.sym(f"i{k}", n) for k, n in enumerate(sizes)]
    f = ca.vertcat(*build(*[[s[j] for j in range(s.numel())] for s in syms]))
    outs = [f] + [ca.reshape(ca.densify(ca.jacobian(f, syms[k])).T, -1, 1) for k in wrt]
    return ca.Function(name, syms, outs)
