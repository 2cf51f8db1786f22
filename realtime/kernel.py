"""The compiled condensing kernel: ``kernel.c`` built with the system C compiler at first use.

Model card
----------
In the paper's linearization mode every stage has the same (A, B), so the
condensed QP is block Toeplitz: its Hessian follows from the impulse
responses Acl^l B in O(N^2 m^2 n) operations, and the whole assembly (free
response, gradient, constant, constraint rows, bounds) is one pass of
straight C loops.  Python's part shrinks to one foreign call.

The shared library is compiled once per source version into the cache
directory (``$LATSTAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/latstab``, else
``~/.cache/latstab``) and loaded with ctypes.  Without a C compiler (or with
``LATSTAB_KERNEL=0``) :func:`available` is false and :func:`realtime.qp.build_qp`
takes the numpy path, which computes the same numbers (tests/realtime
compare both to 1e-9 relative).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sysconfig
import tempfile
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("kernel.c")
#: set to "0" to keep the numpy path
ENV_SWITCH = "LATSTAB_KERNEL"

#: switch the kernel off (and on) at run time; :func:`realtime.qp.build_qp` reads it
enabled = True

_LIB = None
_ZOH = None
_TRIED = False
#: why the kernel is or is not in use (for ``latstab bench`` and error reports)
status = "not loaded yet"


def cache_dir() -> Path:
    """Where compiled kernels are kept."""
    if os.environ.get("LATSTAB_CACHE_DIR"):
        return Path(os.environ["LATSTAB_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "latstab"


def _compiler() -> str | None:
    for cand in (os.environ.get("CC"), (sysconfig.get_config_var("CC") or "").split(" ")[0], "cc", "gcc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def _build(target: Path) -> None:
    cc = _compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC, or install gcc)")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    cmd = [cc, "-O2", "-fPIC", "-shared", "-o", tmp, str(SOURCE)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise RuntimeError(f"compiling {SOURCE.name} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")
    os.replace(tmp, target)           # atomic: concurrent workers never load a half-written file


def _load():
    global _LIB, _ZOH, _TRIED, status
    _TRIED = True
    if os.environ.get(ENV_SWITCH, "1") == "0":
        status = f"disabled by {ENV_SWITCH}=0"
        return None
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]
    target = cache_dir() / f"kernel-{digest}-{platform.machine()}.so"
    try:
        if not target.exists():
            _build(target)
        lib = ctypes.CDLL(str(target))
    except (OSError, RuntimeError) as exc:
        status = f"numpy path: {exc}"
        return None
    fn = lib.latstab_condense_lti
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int] * 4 + [ctypes.c_void_p] * 25
    z = lib.latstab_zoh
    z.restype = ctypes.c_int
    z.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p]
    _LIB, _ZOH = fn, z
    status = f"compiled ({target})"
    return fn


def available() -> bool:
    """True when the compiled kernel is loaded (compiling it on first call)."""
    if not _TRIED:
        _load()
    return _LIB is not None


def zoh(A, dt: float):
    """(Ad, Gam): e^{A dt} and its integral over one sample, so that Gd = Gam G (compiled; see kernel.c).

    The hook :func:`vehicle.discretize.discretize` accepts as ``zoh``; it agrees with
    scipy's expm of the augmented matrix to about 1e-13 (tests/realtime).
    """
    if not available():
        raise RuntimeError(f"the compiled kernel is not available: {status}")
    A = np.ascontiguousarray(A, dtype=float)
    n = A.shape[0]
    out = np.empty((2, n, n))
    if _ZOH(n, A.ctypes.data, float(dt), out.ctypes.data, out.ctypes.data + 8 * n * n) != 0:
        raise ValueError(f"ZOH discretization failed (dt = {dt!r}, A finite: {bool(np.all(np.isfinite(A)))})")
    return out[0], out[1]


def condense_lti(N, n, m, c, addresses_in, addresses_out) -> None:
    """Call the kernel with the addresses of C-contiguous float64 data (see ``kernel.c``).

    In: A, B, K, aff, x0, xref, Q, P, R, H, hlb, hub, ulb, uub.
    Out: Hvv, gv, Tv, HSu, e, t, ulo, uhi, hlo, hhi, constant.
    """
    if not available():
        raise RuntimeError(f"the compiled condensing kernel is not available: {status}")
    if _LIB(N, n, m, c, *addresses_in, *addresses_out) != 0:
        raise MemoryError("condensing kernel: out of memory")
