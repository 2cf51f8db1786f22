"""One control step in one compiled call: the realtime controller's fast path.

Model card
----------
Where the step's problem is time invariant (the paper's linearization at the measured state, ZOH,
no dead time, no steer-rate form, no disturbance estimate) and the compiled kernel is loaded,
:class:`FusedStep` hands the measured state to ``latstab_step`` (``realtime/kernel.c``), which does
in one foreign call what the chain of separate calls does in about forty: the first stage's model
(``latstab_stage``), the horizon's input matrix and affine terms, the decisions' bounds about W0,
then the exact phases of :class:`realtime.chain.SolveChain` in its order (the unconstrained optimum
by Riccati or condensed, the dual active set on the slack-free and on the full QP) and the plan's
states, slack and first command.  Python checks the inputs' shapes and types and the reference
(:func:`vehicle.problem.reference_rows`), C the measured values; an input either refuses sends the
step to the chain, whose checks (:func:`vehicle.problem.check_step_inputs`) name the fault.  The
results come back as the same :class:`~vehicle.problem.MPCProblem` and
:class:`~realtime.qp.QPSolution`, views of one buffer.

It answers only when an exact phase does.  Otherwise (OSQP or the rescue is needed, the stage is
not finite, the bounds are empty, Hvv is not positive definite) it returns None, nothing is
changed, and the controller takes the step through the chain of separate calls, which reports
each case as it always did.  The two paths compute the same numbers up to rounding (the products
here are the kernel's loops where numpy calls BLAS): tests/realtime/test_fused.py compares them
step by step along whole closed loops.
"""
from __future__ import annotations

import time
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from vehicle.derived import MIN_SPEED
from vehicle.models import _state_map, model_structure
from vehicle.plant import plant_states
from vehicle.problem import (NUMBERS, STATE_LIMITS, MPCProblem, _actuator_limits, _state_limits, _static,
                             reference_rows)
from vehicle.records import build_frozen
from vehicle.tires import TireLinearization

from . import kernel
from .qp import CondensedQP, QPSolution, structure

#: the plant speed's limit in the input checks [m/s]
SPEED_LIMIT = STATE_LIMITS["u"]


class Read(NamedTuple):
    """What latstab_step read off its plan for the controller's finish: whether U and X are finite,
    the largest slack, the largest slack per constraint (c,) and the command W0 + G u_0 within the
    actuators' limits (8,)."""
    finite: bool
    top: float
    max_slack: np.ndarray
    command: np.ndarray


#: the raw status of latstab_step's unconstrained answers (info[0]: 1 Riccati, 2 condensed; 3 is the dual's)
RAW_STATUS = {1: "unconstrained optimum meets every row (Riccati, not condensed)",
              2: "unconstrained optimum meets every row"}


@lru_cache(maxsize=32)
def _layout(N: int, n: int, m: int, c: int, n_plant: int) -> dict:
    """Sizes and offsets (in floats) of latstab_step's buffers (see kernel.c)."""
    nu, nc, nn = N * m, N * c, n * n
    stage = 2 * nn + 20 * n + 40
    out = {}
    at = stage
    for name, size in (("B", n * m), ("aff", N * n), ("lo", m), ("hi", m), ("U", nu), ("X", (N + 1) * n),
                       ("z", nu + nc), ("y", nu + 3 * nc), ("info", 16), ("x0", n), ("slack", nc), ("smax", c),
                       ("inc", 8), ("cmd", 8)):
        out[name] = slice(at, at + size)
        at += size
    qp = {}
    q = 0
    for name, size in (("L", nu * nu), ("Hvv", nu * nu), ("g", nu + nc), ("Tv", nu * nu), ("HSu", nc * nu),
                       ("e", N * n), ("t", nu), ("const", 1), ("lo", nu + 3 * nc), ("hi", nu + 3 * nc)):
        qp[name] = slice(q, q + size)
        q += size
    # the inputs after the stage's dp: xref, kappa, W0, bank, W_dec, the plant state, y_ref, psi_ref
    return {"out": out, "out_size": at, "qp": qp, "qp_size": q, "stp_size": N * n + N + 9 + m + n_plant + 2}


class FusedStep:
    """The one-call step of a :class:`realtime.controller.RealtimeMPC` (see the module card)."""

    def __init__(self, mpc):
        self.mpc = mpc
        #: whether the last step was answered here (False: the chain of separate calls took it)
        self.last_answered = False
        self._forget()

    def _forget(self) -> None:
        """Drop what is cached by identity or address (also in a copy: see ``__getstate__``)."""
        self._const = None          # (st, K, io, cst, dual budget) of the last packed constants
        self._ptrs = None           # (struct, io, iopt, cst, table, its address) of the last pointer table
        self._static_ok = None      # ((settings, params, tire, chain), whether they allow the path)
        # the inputs' buffer and two QP buffers used in turn (a step's QP stays intact through the
        # next step, whose chain may shift its working set), with their addresses
        self._bufs = None
        self._turn = 0

    def __getstate__(self):
        # a copy or pickle of the controller carries no addresses of the original's arrays
        state = dict(self.__dict__)
        for k in ("_const", "_ptrs", "_static_ok", "_bufs"):
            state[k] = None
        return state

    def usable(self) -> bool:
        """Whether this step may go through the one-call path: the controller's settings, solve
        chain and tire law are ones it reproduces, and the first step (which computes the
        pre-stabilizing gain) is behind."""
        mpc = self.mpc
        chain = mpc.backend
        key = (mpc.settings, mpc.params, mpc.tire, chain)
        if self._static_ok is None or self._static_ok[0] != key:
            from .chain import SolveChain
            s = mpc.settings
            ok = (isinstance(chain, SolveChain) and s.linearization == "paper" and s.discretization == "zoh"
                  and not s.dead_time and not s.steer_rate_max and not s.steer_time_constant and not s.offset_free
                  and kernel.available() and kernel._STEP is not None
                  and kernel._stage_constants(mpc.params, mpc.tire) is not None)
            self._static_ok = (key, ok)
        return (self._static_ok[1] and mpc._K is not None and kernel.enabled and not mpc.refresh_gain
                and mpc.estimator is None and not ({"unconstrained", "dual"} & chain.skip)
                and chain.settings["time_limit"] >= 1e9)

    def step(self, plant_x, W0, x_ref, *, bank, kappa, y_ref, psi_ref, actuation):
        """(problem, solution, (build, condense) seconds, :class:`Read`) of one step, or None:
        take the step through the chain of separate calls (which also refuses bad inputs, with
        :func:`vehicle.problem.build_problem`'s messages)."""
        t0 = time.perf_counter()
        mpc = self.mpc
        p, settings, chain = mpc.params, mpc.settings, mpc.backend
        N = settings.N
        # shapes, types and the reference here, measured values in C (latstab_step returns 14); a
        # refused input goes to the chain, whose checks name the fault
        plant_x, W0, kap = np.asarray(plant_x, float), np.asarray(W0, float), np.asarray(kappa, float)
        dp0, kind, index = kernel._stage_constants(p, mpc.tire)
        if (plant_x.shape != (len(plant_states(p)),) or W0.shape != (8,) or not (kap.ndim == 0 or kap.shape == (N,))
                or not all(isinstance(v, NUMBERS) for v in (bank, y_ref, psi_ref))):
            return None
        if actuation is not None:     # checked, not used: it matters to the dead time and rate forms only
            act = np.asarray(actuation, float)
            if act.shape != (8,) or not np.isfinite(act).all():
                return None
        u = float(plant_x[index[0]])
        if not MIN_SPEED <= u <= SPEED_LIMIT:
            return None
        struct = model_structure(p, u, settings.variant, settings.path_model)
        states = struct.states
        n = len(states)
        st = _static(p, settings, states, u)
        if st["P"] is None or (st["torque_rows"].size and settings.friction_circle and not st["slip_caps"]):
            return None
        try:
            x_ref = reference_rows(x_ref, n, N)
        except ValueError:
            return None
        io, cst = self._constants(st, struct, N, n, plant_x.size)
        m, c = st["G"].shape[1], len(st["names"])
        lay = _layout(N, n, m, c, plant_x.size)
        kap = np.full(N, float(kap)) if kap.ndim == 0 else kap.copy()
        # the stage kernel's inputs, as realtime.kernel.stage packs them
        iopt, iopt_caps, _, cuts = kernel._stage_options(states, struct.col_v, struct.col_r, struct.col_omega,
                                                         struct.slip_law, kind, index.size > 5)
        ptrs = self._pointers(struct, io, iopt_caps if st["slip_caps"] else iopt, cst)
        k = index.size
        # the stage kernel's dp (as kernel.stage packs it), then latstab_step's own inputs
        stp, p_stp, qpb, p_qpb = self._buffers(lay)
        np.concatenate((plant_x[index], dp0[k:9], W0, (bank, settings.dt), dp0[19:], x_ref.ravel(), kap, W0,
                        (bank,), W0[st["w_index"]], plant_x, (y_ref, psi_ref)), out=stp)
        out = np.empty(lay["out_size"])          # new every step: the problem and plan are views of it
        first = mpc._prev is None or (mpc._prev.solution is not None and mpc._prev.solution.phase == "unconstrained")
        t1 = time.perf_counter()
        rc = kernel._STEP(int(first), int(chain._needs_slack), chain.CERT_MARGIN, ptrs, p_stp, out.ctypes.data, p_qpb)
        if rc != 0:
            return None
        o = lay["out"]
        info = out[o["info"]]
        phase = int(info[0])
        S = out[:o["B"].start]
        tv = S[cuts[8]]
        tires = build_frozen(TireLinearization, alpha=tv[0:4], sigma=tv[4:8], F_z=tv[8:12], F_x=tv[12:16],
                             F_y=tv[16:20], c_alpha=tv[20:24], c_sigma=tv[24:28])
        # every stage repeats one model: read-only views with a zero stage stride, cut from one view of
        # the stage block and B (one array constructor instead of six)
        rows = out[:o["B"].stop]
        rep = np.ndarray((N, rows.size), buffer=rows, strides=(0, 8))
        rep.setflags(write=False)
        a_, e_, d_, cp_, ck_ = cuts[:5]
        x0 = out[o["x0"]]
        problem = build_frozen(
            MPCProblem, states=states, decisions=st["decisions"], constraint_names=st["names"], N=N, dt=settings.dt,
            A=rep[:, a_].reshape(N, n, n), B=rep[:, o["B"]].reshape(N, n, m), Ed=rep[:, e_].reshape(N, n, 8),
            Dd=rep[:, d_], Cphi=rep[:, cp_], Ckap=rep[:, ck_], x0=x0, x_ref=x_ref, Q=st["Q"], R=st["R"], P=st["P"],
            u_lb=out[o["lo"]], u_ub=out[o["hi"]], H=st["H"], h_lb=st["h_lb"], h_ub=st["h_ub"], rho=st["rho"],
            G=st["G"], W0=W0, bank=float(bank), kappa=kap, rho_quadratic=st["rho_quadratic"],
            info={"linearization": settings.linearization, "speed": u, "tires": tires, "time_invariant": True,
                  "start_x": plant_x})
        z, y = out[o["z"]], out[o["y"]]
        U, X = out[o["U"]].reshape(N, m), out[o["X"]].reshape(N + 1, n)
        if phase == 3:
            codes = info[3:7].tolist()
            soft = codes[2] != -9 or bool(chain._needs_slack)
            tried = ((int(codes[0]), int(codes[1])),) if codes[2] == -9 else \
                ((int(codes[0]), int(codes[1])), (int(codes[2]), int(codes[3])))
            slack = out[o["slack"]].reshape(N, c)
            sol = QPSolution(u=U, slack=slack, status="optimal",
                             raw_status=f"dual active set ({'full QP' if soft else 'slack-free QP'}), KKT checked",
                             iterations=int(info[1]), solve_time=info[14], objective=float(info[2]), z=z, y=y,
                             phase="dual", x=X)
            condensed = LazyQP(qpb, lay["qp"], cst[_cst_hss(N, n, m, c)], (N, m, c), problem, mpc._K)
            chain.record_dual(structure(N, m, c), condensed, sol, tried, top=float(info[9]))
        else:
            sol = QPSolution(u=U, slack=out[o["slack"]].reshape(N, c), status="optimal",
                             raw_status=RAW_STATUS[phase], iterations=0, solve_time=info[14],
                             objective=float(info[2]), z=z, y=y, phase="unconstrained", x=X)
            chain.record_unconstrained()
        read = Read(bool(info[8]), float(info[9]), out[o["smax"]], out[o["cmd"]])
        return problem, sol, ((t1 - t0) + info[12], info[13]), read

    def _buffers(self, lay: dict) -> tuple:
        """(inputs buffer, its address, this step's QP buffer, its address): kept per layout; the two
        QP buffers take turns."""
        size = kernel._ST["SIZE"] + lay["stp_size"]
        b = self._bufs
        if b is None or b[0] is not lay:
            stp, q0, q1 = np.empty(size), np.empty(lay["qp_size"]), np.empty(lay["qp_size"])
            b = self._bufs = (lay, stp, stp.ctypes.data, ((q0, q0.ctypes.data), (q1, q1.ctypes.data)))
        self._turn ^= 1
        q, pq = b[3][self._turn]
        return b[1], b[2], q, pq

    def _pointers(self, struct, io: np.ndarray, iopt: np.ndarray, cst: np.ndarray) -> int:
        """The address of latstab_step's pointer table (io, iopt, the structure's arrays, cst, dpotrf),
        built once per structure and set of constants (the table holds what it points to)."""
        hit = self._ptrs
        if hit is not None and hit[0] is struct and hit[1] is io and hit[2] is iopt and hit[3] is cst:
            return hit[5]
        table = np.array([io.ctypes.data, iopt.ctypes.data, *kernel._struct_addresses(struct), cst.ctypes.data,
                          kernel._lapack_pointer("dpotrf") or 0], dtype=np.uint64)
        self._ptrs = (struct, io, iopt, cst, table, table.ctypes.data)
        return self._ptrs[5]

    def _constants(self, st: dict, struct, N: int, n: int, n_plant: int) -> tuple:
        """(io, cst): latstab_step's integer options and read-only constants, packed once per set of
        static rows (the same dict while the speed is held) and gain."""
        K = self.mpc._K
        dual_budget = min(self.mpc.backend.DUAL_MAX_ITER, int(self.mpc.backend.settings["max_iter"]))
        hit = self._const
        if hit is not None and hit[0] is st and hit[1] is K and hit[4] == dual_budget:
            return hit[2], hit[3]
        m, c = st["G"].shape[1], len(st["names"])
        tq, tw = st["torque_rows"], st["torque_wheels"]
        p = self.mpc.params
        sidx, sign, (my, mpsi) = _state_map(plant_states(p), struct.states, struct.kind.startswith("vhs"))
        io = np.array([N, n, m, c, tq.size, dual_budget, int(bool(st["slip_caps"])),
                       int(bool(self.mpc.settings.friction_circle)), n_plant, *tq, *tw, *sidx], dtype=np.int32)
        a_lo, a_hi, w_lo, w_hi = _actuator_limits(p)
        Hss = (2 * np.tile(st["rho_quadratic"], N) if st["rho_quadratic"] is not None else np.zeros(N * c))
        cst = np.concatenate([np.ravel(a) for a in (K, st["Q"], st["P"], st["R"], st["H"], st["h_lb"], st["h_ub"],
                                                    st["rho"], Hss, st["lo_abs"], st["hi_abs"], st["TG"],
                                                    _state_limits(plant_states(p)), w_lo, w_hi, sign, my, mpsi,
                                                    st["G"], a_lo, a_hi)]).astype(float)
        for a in (io, cst):
            a.setflags(write=False)
        self._const = (st, K, io, cst, dual_budget)
        return io, cst


class LazyQP:
    """The condensed QP a one-call step's dual method solved, as :class:`CondensedQP` when called
    (built only when the next step's chain shifts its working set); a plain object, so a controller
    holding one still pickles."""

    def __init__(self, qpb, q: dict, Hss, dims: tuple, problem, K):
        self.qpb, self.q, self.Hss, self.dims, self.problem, self.K = qpb, q, Hss, dims, problem, K

    def __call__(self) -> CondensedQP:
        (N, m, c), qpb, q = self.dims, self.qpb, self.q
        nu, nc = N * m, N * c
        return CondensedQP(structure(N, m, c), qpb[q["Hvv"]].reshape(nu, nu), self.Hss, qpb[q["g"]],
                           qpb[q["Tv"]].reshape(nu, nu), qpb[q["HSu"]].reshape(nc, nu), qpb[q["lo"]], qpb[q["hi"]],
                           float(qpb[q["const"]][0]), None, qpb[q["e"]], qpb[q["t"]], source=(self.problem, self.K),
                           hvv_factor=(qpb[q["L"]].reshape(nu, nu), 0))


@lru_cache(maxsize=32)
def _cst_hss(N: int, n: int, m: int, c: int) -> slice:
    """Where Hss sits in latstab_step's constants."""
    start = m * n + 2 * n * n + m * m + c * n + 3 * c
    return slice(start, start + N * c)

