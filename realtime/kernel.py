"""The compiled kernel: ``kernel.c`` built with the system C compiler at first use.

Model card
----------
Four entry points, each one foreign call where numpy would make dozens:

* :func:`stage`: the first stage's linear model at the measured state (slips, loads, the tire
  law's linearization, the model assembled from the vehicle's cached
  :class:`~vehicle.models.ModelStructure`, the ZOH, and the torque caps), the hook
  :func:`vehicle.problem.build_problem` accepts; :func:`zoh` alone for the other stages'
  models.
* :func:`condense_lti`: in the paper's linearization mode every stage has the same (A, B), so
  the condensed QP is block Toeplitz: its Hessian follows from the impulse responses Acl^l B
  in O(N^2 m^2 n) operations, and the whole assembly (free response, gradient, constant,
  constraint rows, bounds) is one pass of straight C loops.
* :func:`unconstrained`: the QP's unconstrained optimum and whether it meets every row.
* :func:`dual_qp`: the condensed QP by the dual active-set method of Goldfarb and Idnani.

The shared library is compiled once per source version into the cache
directory (``$LATSTAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/latstab``, else
``~/.cache/latstab``) and loaded with ctypes.  Without a C compiler (or with
``LATSTAB_KERNEL=0``) :func:`available` is false and the numpy paths compute the
same numbers (tests/realtime compare them); the dual solver's steps then go to OSQP.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
from functools import lru_cache
from pathlib import Path

import numpy as np

from vehicle.ops import build_shared, cache_dir

SOURCE = Path(__file__).with_name("kernel.c")
#: set to "0" to keep the numpy path
ENV_SWITCH = "LATSTAB_KERNEL"

#: switch the kernel off (and on) at run time; :func:`realtime.qp.build_qp` reads it
enabled = True

_LIB = None
_ZOH = None
_STAGE = None
_DUAL = None
_UNC = None
_ROLLOUT = None
_KKT = None
_LQ = None
_STEP = None
_TRIED = False
#: why the kernel is or is not in use (for ``latstab bench`` and error reports)
status = "not loaded yet"


#: -O3: the dual solver's row updates and rotations vectorize (2-3x against -O2 on the EV's QPs);
#: no -ffast-math and no -march, so each sum keeps its order and the numbers are -O2's
FLAGS = ("-O3", "-fPIC", "-shared")


def _build(target: Path) -> None:
    build_shared(SOURCE, target, FLAGS)


def _load():
    global _LIB, _ZOH, _STAGE, _DUAL, _UNC, _ROLLOUT, _KKT, _LQ, _STEP, _TRIED, status
    _TRIED = True
    if os.environ.get(ENV_SWITCH, "1") == "0":
        status = f"disabled by {ENV_SWITCH}=0"
        return None
    digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(FLAGS).encode()).hexdigest()[:16]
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
    s = lib.latstab_stage
    s.restype = ctypes.c_int
    s.argtypes = [ctypes.c_void_p] * 10
    q = lib.latstab_mpc_dual
    q.restype = ctypes.c_int
    q.argtypes = [ctypes.c_int] * 4 + [ctypes.c_double] * 3 + [ctypes.c_void_p] * 11
    c = lib.latstab_unconstrained
    c.restype = ctypes.c_int
    c.argtypes = [ctypes.c_int] * 2 + [ctypes.c_void_p] * 7 + [ctypes.c_double] + [ctypes.c_void_p] * 5
    ro = lib.latstab_rollout
    ro.restype = ctypes.c_int
    ro.argtypes = [ctypes.c_int] * 4 + [ctypes.c_void_p] * 6
    kk = lib.latstab_kkt_check
    kk.restype = ctypes.c_int
    kk.argtypes = [ctypes.c_int] * 2 + [ctypes.c_double] + [ctypes.c_void_p] * 10
    lq = lib.latstab_lq_unconstrained
    lq.restype = ctypes.c_int
    lq.argtypes = [ctypes.c_int] * 5 + [ctypes.c_void_p] * 16
    st = lib.latstab_step
    st.restype = ctypes.c_int
    st.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double] + [ctypes.c_void_p] * 4
    _LIB, _ZOH, _STAGE, _DUAL, _UNC, _ROLLOUT, _KKT, _LQ, _STEP = fn, z, s, q, c, ro, kk, lq, st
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


def rollout(problem, u: np.ndarray) -> np.ndarray:
    """The plan's states (N+1, n) under decisions u (N, m): :meth:`vehicle.problem.MPCProblem.simulate`
    in one compiled call (which it falls back to without the kernel)."""
    if not (enabled and available()):
        return problem.simulate(u)
    N, n, m = problem.N, problem.n, problem.m
    lti = problem.A.strides[0] == 0 and problem.B.strides[0] == 0       # one block repeated (read-only views)
    A = np.ascontiguousarray(problem.A[0] if lti else problem.A, dtype=float)
    B = np.ascontiguousarray(problem.B[0] if lti else problem.B, dtype=float)
    aff = np.ascontiguousarray(problem.affine(), dtype=float)
    x0 = np.ascontiguousarray(problem.x0, dtype=float)
    U = np.ascontiguousarray(u, dtype=float)
    if U.shape != (N, m):
        raise ValueError(f"decisions must have shape ({N}, {m}), got {U.shape}")
    X = np.empty((N + 1, n))
    _ROLLOUT(N, n, m, 0 if lti else 1, A.ctypes.data, B.ctypes.data, aff.ctypes.data, x0.ctypes.data,
             U.ctypes.data, X.ctypes.data)
    return X


def lq_unconstrained(problem) -> tuple[int, np.ndarray, np.ndarray, float]:
    """(code, U (N, m), X (N+1, n), objective): the step problem's unconstrained optimum by a backward
    Riccati recursion in one compiled call, without condensing (``latstab_lq_unconstrained``).

    ``code`` 0: U meets every input bound and X every state row, so with zero slack it is the
    condensed QP's optimum; 1: a row is violated; -1: a stage's R + B'SB is not positive definite
    or a result is not finite.  The objective is the problem's cost (:meth:`MPCProblem.cost`).
    """
    if not available():
        raise RuntimeError(f"the compiled kernel is not available: {status}")
    N, n, m = problem.N, problem.n, problem.m
    c = len(problem.constraint_names)
    lti = problem.A.strides[0] == 0 and problem.B.strides[0] == 0       # one block repeated (read-only views)
    # one input buffer and one output buffer: two address lookups instead of sixteen
    flat = np.concatenate([np.ravel(a) for a in (
        problem.A[0] if lti else problem.A, problem.B[0] if lti else problem.B, problem.affine(), problem.x0,
        problem.x_ref, problem.Q, problem.P, problem.R, problem.H, problem.h_lb, problem.h_ub, problem.u_lb,
        problem.u_ub)]).astype(float, copy=False)
    ins, outs = _lq_offsets(N, n, m, c, lti)
    if flat.size != ins[-1]:
        raise ValueError(f"the problem's arrays do not have the shapes of N = {N}, n = {n}, m = {m}, c = {c}")
    out = np.empty(outs[-1])
    pi, po = flat.ctypes.data, out.ctypes.data
    rc = _LQ(N, n, m, c, 0 if lti else 1, *(pi + 8 * o for o in ins[:-1]), *(po + 8 * o for o in outs[:-1]))
    U = out[:outs[1]].reshape(N, m)
    X = out[outs[1]:outs[2]].reshape(N + 1, n)
    return rc, U, X, float(out[outs[2]])


@lru_cache(maxsize=32)
def _lq_offsets(N: int, n: int, m: int, c: int, lti: bool) -> tuple[tuple, tuple]:
    """Start offsets (in floats) of latstab_lq_unconstrained's 13 inputs and 3 outputs in their
    buffers, each followed by the buffer's size."""
    blocks = 1 if lti else N
    sizes_in = (blocks * n * n, blocks * n * m, N * n, n, N * n, n * n, n * n, m * m, c * n, c, c, m, m)
    sizes_out = (N * m, (N + 1) * n, 1)
    return tuple(np.concatenate([[0], np.cumsum(sizes_in)]).tolist()), \
        tuple(np.concatenate([[0], np.cumsum(sizes_out)]).tolist())


def condense_lti(N, n, m, c, addresses_in, addresses_out) -> None:
    """Call the kernel with the addresses of C-contiguous float64 data (see ``kernel.c``).

    In: A, B, K, aff, x0, xref, Q, P, R, H, hlb, hub, ulb, uub.
    Out: Hvv, gv, Tv, HSu, e, t, ulo, uhi, hlo, hhi, constant.
    """
    if not available():
        raise RuntimeError(f"the compiled condensing kernel is not available: {status}")
    if _LIB(N, n, m, c, *addresses_in, *addresses_out) != 0:
        raise MemoryError("condensing kernel: out of memory")


# --- one stage's linear model (latstab_stage) ----------------------------------------------

#: dp layout of latstab_stage (kernel.c's ST_* enum)
_ST = dict(U=0, VY=1, R=2, PHI=3, PHID=4, OMEGA=5, W0=9, BANK=17, DT=18, A=19, S=23, SIDE=27, SHARE=31,
           MASS=35, G=36, C1=37, C2=38, RW=39, TIRE=40, LAMBDA=45, MUX=46, MUY=47, ROLL=48, FLOOR=49, SIZE=50)


def _tire_code(tire):
    """(kind, [C_alpha, C_sigma, mu, C, E]) for the tire laws the kernel knows, else None."""
    from vehicle.tires import DugoffTire, LinearTire, PacejkaTire
    t = type(tire)
    if isinstance(tire.C_alpha, tuple) or getattr(tire, "F_z0", None) is not None:
        return None           # per-axle or load-scaled stiffness: the numpy path (one law per call in C)
    if t is DugoffTire and tire.form in ("tan", "small_angle"):
        return (0 if tire.form == "tan" else 1), [tire.C_alpha, tire.C_sigma, tire.mu, 0.0, 0.0]
    if t is PacejkaTire:
        return 2, [tire.C_alpha, tire.C_sigma, tire.mu, tire.C, tire.E]
    if t is LinearTire:
        return 3, [tire.C_alpha, tire.C_sigma, 0.0, 0.0, 0.0]
    return None


@lru_cache(maxsize=64)
def _stage_constants(p, tire):
    """(dp template, tire kind, plant-state indices) per vehicle and tire law, or None (numpy path)."""
    from vehicle.derived import _corners, rollover_coefficients
    from vehicle.models import vhs
    from vehicle.params import GRAVITY
    from vehicle.plant import plant_states
    from vehicle.tires import DUGOFF_S_FLOOR
    code = _tire_code(tire)
    if code is None:
        return None
    names = plant_states(p)
    a, s, side, share = _corners(p)
    dp = np.zeros(_ST["SIZE"])
    for key, vals in (("A", a), ("S", s), ("SIDE", side), ("SHARE", share), ("TIRE", code[1])):
        dp[_ST[key]:_ST[key] + len(vals)] = vals
    c1, c2 = rollover_coefficients(p)
    dp[[_ST["MASS"], _ST["G"], _ST["C1"], _ST["C2"], _ST["RW"], _ST["LAMBDA"], _ST["MUX"], _ST["MUY"],
        _ST["ROLL"], _ST["FLOOR"]]] = [p.m, GRAVITY, c1, c2, p.R_w, p.lambda_max, p.mu_x, p.mu_y,
                                       vhs.ROLL_SIGN if p.model == "vhs" else 1.0, DUGOFF_S_FLOOR]
    omega = [names.index(f"omega_{w}") for w in ("fl", "fr", "rl", "rr")] if "omega_fl" in names else []
    index = np.array([names.index(k) for k in ("u", "v_y", "r", "phi", "phi_dot")] + omega)
    dp.setflags(write=False)
    return dp, code[0], index


@lru_cache(maxsize=64)
def _stage_options(st: tuple, col_v: int, col_r: int, col_omega: int, slip_law: bool, kind: int,
                   wheels: bool) -> tuple:
    """(iopt with and without caps, output size, slices of the output) of a model structure's layout
    (states, columns, slip law), tire law and plant (with wheel states or not)."""
    n = len(st)
    iopt = np.array([n, col_v, col_r, col_omega, int(slip_law), kind, 0,
                     st.index("phi"), st.index("phi_dot"), int(wheels)], dtype=np.int32)
    with_caps = iopt.copy()
    with_caps[6] = 1
    for a in (iopt, with_caps):
        a.setflags(write=False)
    sizes = [n * n, 8 * n, n, n, n, n * n, 8 * n, n, 28, 12]
    ends = np.cumsum(sizes).tolist()
    cuts = [slice(e - s, e) for s, e in zip(sizes, ends)]
    return iopt, with_caps, ends[-1], cuts


def stage(p, settings, plant_x, W0, tire, bank: float = 0.0, x0=None):
    """One stage's (OperatingPoint, DiscreteModel, caps) in one compiled call, or None.

    The hook :func:`vehicle.problem.build_problem` accepts as ``stage``: the same
    numbers as its numpy path (operating point, linear model, ZOH and, given the
    model state ``x0``, the torque caps: ``caps = (drive, brake, circle)``, each (4,)
    [N m]).  None (the caller then takes the numpy path) when the kernel is off,
    the discretization is not ZOH, the tire law is not one the kernel knows, or a
    result is not finite.
    """
    if not (enabled and available()) or settings.discretization != "zoh":
        return None
    consts = _stage_constants(p, tire)
    if consts is None:
        return None
    dp0, kind, index = consts
    x = np.asarray(plant_x, dtype=float)
    u = float(x[index[0]])
    struct = _vehicle().model_structure(p, u, settings.variant, settings.path_model)
    wheels = index.size > 5
    iopt, iopt_caps, size, cuts = _stage_options(struct.states, struct.col_v, struct.col_r, struct.col_omega,
                                                 struct.slip_law, kind, wheels)
    addr = _struct_addresses(struct)
    dp = dp0.copy()
    dp[:index.size] = x[index]
    W0 = np.asarray(W0, dtype=float)
    dp[9:17] = W0
    dp[17], dp[18] = bank, settings.dt
    if x0 is not None:
        x0 = np.ascontiguousarray(x0, dtype=float)
    out = np.empty(size)
    rc = _STAGE((iopt if x0 is None else iopt_caps).ctypes.data, dp.ctypes.data,
                x0.ctypes.data if x0 is not None else None, *addr, out.ctypes.data)
    if rc != 0:
        return None
    return _stage_result(p, settings, struct, u, W0, dp, wheels, out, cuts, x0 is not None)


_ADDRESSES: dict = {}


def _struct_addresses(struct) -> tuple:
    """The addresses of a model structure's read-only arrays, looked up once per structure (the
    entry holds the structure, so its arrays stay alive and its id is not reused)."""
    hit = _ADDRESSES.get(id(struct))
    if hit is not None and hit[0] is struct:
        return hit[1]
    addr = tuple(a.ctypes.data for a in (struct.A_struct, struct.BL, struct.T_fixed, struct.E_direct, struct.C_phi,
                                         struct.C_kappa))
    if len(_ADDRESSES) > 256:
        _ADDRESSES.clear()
    _ADDRESSES[id(struct)] = (struct, addr)
    return addr


@lru_cache(maxsize=1)
def _vehicle():
    """What the stage kernel takes from vehicle/, imported on first use."""
    from types import SimpleNamespace
    from vehicle.discretize import DiscreteModel
    from vehicle.geometry import ACTUATORS
    from vehicle.models import LinearModel, OperatingPoint, actuator_matrix, model_structure
    from vehicle.records import build_frozen
    from vehicle.tires import TireLinearization
    return SimpleNamespace(DiscreteModel=DiscreteModel, LinearModel=LinearModel, OperatingPoint=OperatingPoint,
                           TireLinearization=TireLinearization, actuator_matrix=actuator_matrix,
                           model_structure=model_structure, build=build_frozen, ACTUATORS=ACTUATORS)


def _stage_result(p, settings, struct, u, W0, dp, wheels, out, cuts, caps):
    V = _vehicle()
    n = len(struct.states)
    Ad, Ed, Dd, Cdp, Cdk, A, E, D, tv, cv = [out[c] for c in cuts]
    tires = V.build(V.TireLinearization, alpha=tv[0:4], sigma=tv[4:8], F_z=tv[8:12], F_x=tv[12:16],
                    F_y=tv[16:20], c_alpha=tv[20:24], c_sigma=tv[24:28])
    op = V.build(V.OperatingPoint, speed=u, actuation=W0, tires=tires, yaw_rate=float(dp[2]),
                 omega=dp[5:9].copy() if wheels else np.full(4, u / p.R_w))
    T_w = V.actuator_matrix(settings.actuators)
    E, Ed = E.reshape(n, 8), Ed.reshape(n, 8)
    model = V.build(V.LinearModel, kind=struct.kind, variant=settings.variant, states=struct.states,
                    inputs=V.ACTUATORS, A=A.reshape(n, n), E=E, B=E @ T_w, D=D, C_phi=struct.C_phi,
                    C_kappa=struct.C_kappa, T_w=T_w, speed=u)
    d = V.build(V.DiscreteModel, model=model, dt=float(settings.dt), method="zoh", Ad=Ad.reshape(n, n), Ed=Ed,
                Bd=Ed @ T_w, Dd=Dd, Cd_phi=Cdp, Cd_kappa=Cdk)
    return op, d, ((cv[:4], cv[4:8], cv[8:]) if caps else None)


# --- the condensed QP by the dual active-set method (latstab_mpc_dual) ---------------------

#: latstab_mpc_dual's return codes
DUAL_STATUS = {0: "optimal", 1: "infeasible", 2: "max_iter", 3: "degenerate", 4: "no slack curvature",
               5: "priced above rho", 6: "KKT check failed", 7: "time limit", -1: "out of memory"}


def dual_qp(qp, L, soft: bool, max_iter: int = 500, margin: float = 1e-3, rtol: float = 1e-9,
            time_limit: float | None = None):
    """(status code, z, y, info) of the condensed QP ``qp`` by the compiled dual active-set method.

    ``L``: the Cholesky factor of ``qp.Hvv`` (lower).  ``soft`` solves the full
    exact-penalty QP, else the slack-free one (its optimum certified when every
    state-row multiplier is below (1 - margin) rho).  ``z`` = [v, s] and ``y`` (OSQP's
    rows and signs) are the QP's; ``info`` = (iterations, stationarity residual relative
    to the gradient's scale, worst row violation relative to its tolerance, active rows).
    ``time_limit`` [s] stops it between iterations.  The point is returned as optimal only after the full QP's KKT conditions were
    checked in C (status 0); see ``DUAL_STATUS`` for the others.
    """
    if not available():
        raise RuntimeError(f"the compiled kernel is not available: {status}")
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    Lc = np.ascontiguousarray(L, dtype=float)
    arrays = [Lc, qp.Hvv, qp.g, qp.Hss, qp.Tv, qp.HSu, qp.lower, qp.upper]
    arrays = [np.ascontiguousarray(a, dtype=float) for a in arrays]
    z = np.empty(nu + nc)
    y = np.empty(nu + 3 * nc)
    info = np.zeros(4)
    rc = _DUAL(nu, nc, int(bool(soft)), int(max_iter), float(margin), float(rtol), float(time_limit or 0.0),
               *(a.ctypes.data for a in arrays), z.ctypes.data, y.ctypes.data, info.ctypes.data)
    return rc, z, y, info


def kkt_check(qp, z, y, rtol: float = 1e-9) -> tuple[bool, float, float]:
    """(holds, stationarity residual / scale, worst row violation / tolerance) of the full
    exact-penalty QP's KKT conditions at (z, y), OSQP's rows and signs: the check
    :func:`dual_qp` passes every point through before calling it optimal."""
    if not available():
        raise RuntimeError(f"the compiled kernel is not available: {status}")
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (qp.Hvv, qp.g, qp.Hss, qp.Tv, qp.HSu, qp.lower,
                                                             qp.upper, z, y)]
    if arrays[7].shape != (nu + nc,) or arrays[8].shape != (nu + 3 * nc,):
        raise ValueError(f"z must have {nu + nc} entries and y {nu + 3 * nc}")
    info = np.zeros(4)
    rc = _KKT(nu, nc, float(rtol), *(a.ctypes.data for a in arrays), info.ctypes.data)
    return rc == 0, float(info[1]), float(info[2])


def unconstrained(qp):
    """(code, L, v, u, objective): the condensed QP's unconstrained optimum in one compiled call.

    ``L`` is the Cholesky factor of ``qp.Hvv`` (lower, zeros above), ``v`` the minimizer
    of the cost alone, ``u = Tv v + t`` and the objective with the constant.  ``code`` 0:
    ``v`` meets every row, so it is the QP's optimum; 1: a row is violated; -1: Hvv is
    not positive definite (or a result not finite).
    """
    if not available():
        raise RuntimeError(f"the compiled kernel is not available: {status}")
    st = qp.structure
    nu, nc = st.N * st.m, st.N * st.c
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (qp.Hvv, qp.g, qp.Tv, qp.HSu, qp.lower, qp.upper,
                                                             qp.free_u)]
    out = np.empty(nu * nu + 2 * nu + 1)
    L, v, u, obj = out[:nu * nu].reshape(nu, nu), out[nu * nu:nu * nu + nu], out[nu * nu + nu:-1], out[-1:]
    rc = _UNC(nu, nc, *(a.ctypes.data for a in arrays), float(qp.constant), L.ctypes.data, v.ctypes.data,
              u.ctypes.data, obj.ctypes.data, _lapack_pointer("dpotrf"))
    return rc, L, v, u, float(obj[0])


@lru_cache(maxsize=8)
def _lapack_pointer(name: str):
    """The address of scipy's LAPACK routine ``name`` (Fortran interface), or None (the kernel's own loops).

    scipy exports its LAPACK to compiled code as capsules (``scipy.linalg.cython_lapack``);
    the blocked, vectorized dpotrf is 1.5-2x faster than plain loops from nu = 50 up.
    """
    try:
        from scipy.linalg import cython_lapack
        cap = cython_lapack.__pyx_capi__[name]
        api = ctypes.pythonapi
        api.PyCapsule_GetName.restype = ctypes.c_char_p
        api.PyCapsule_GetName.argtypes = [ctypes.py_object]
        api.PyCapsule_GetPointer.restype = ctypes.c_void_p
        api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        return api.PyCapsule_GetPointer(cap, api.PyCapsule_GetName(cap)) or None
    except (ImportError, KeyError, AttributeError, ValueError):
        return None
