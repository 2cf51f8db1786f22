"""Offset-free tracking: constant disturbances on the model, their Kalman filter, and what an MPC
remembers between steps (the commands on their way, the servo's angle).

Model card
----------
**Disturbance model** (Pannocchia and Rawlings 2003; Maeder, Borrelli and Morari 2009).  The MPC's
model predicts with an error on a mismatched plant (a cornering stiffness 30 % off, a side force it
does not know, a tire law or a suspension it does not have).  One constant acceleration is added
to each dynamic row of the vehicle's body (:func:`disturbance_names`):

* ``lateral`` [m/s^2] on v_y_dot, ``yaw`` [rad/s^2] on r_dot, ``roll`` [rad/s^2] on phi_ddot (ISO
  sign: positive rolls the right side down);
* the general EV also ``wheel_fl .. wheel_rr`` [rad/s^2] on each wheel's omega_dot.

In continuous time x_dot = A x + E W + D + E_d d, d_dot = 0, and the model's discrete form holds d
exactly like the actuation (B_d = int_0^dt e^{A s} ds E_d, :func:`vehicle.discretize.discretize_held`).
A force or a moment the model lacks, at any point of the body, is a combination of them: a wrong
tire stiffness, a crosswind, a roll spring the model does not know.  The pose rows (e_y, e_psi, y)
and the servo's are kinematics, exact on a plant that keeps the interface's conventions
(``latstab plant-check``), and carry none.

**Estimator** (:class:`StateEstimator`, ``offset_free = true``): a Kalman filter of the body states,
the servo states (``steer_time_constant``) and d.  Each step it predicts from the last estimate
over the last sample with the commands the actuators actually received then (the dead time's
queue, :func:`command_pieces`), exactly, on the step's linearization; it measures the body states
and, where the plant reports ``actuation``, the servo's angle.  Its covariance is propagated each
step (a time-varying filter), starting from the steady state of the first step's model.  Noise
levels are settings of ``[controller]``: ``disturbance_noise`` (per-sample standard deviations of
d's random walk), ``state_noise`` (of the model's prediction error per sample), ``measurement_noise``
(of each measured state).  The augmented pair is checked detectable at the first step
(:func:`check_detectable`), and refused with a reason if it is not.

At a closed-loop steady state the filter's innovation is zero (one disturbance per dynamic row:
whatever the plant's steady mismatch in them, some d explains it), so its estimate of the body
equals the measurement, and the MPC's steady-state target (:mod:`vehicle.targets`) puts the tracked
output on its reference: no steady offset, by construction, as long as the closed loop is stable
(``latstab stability``).

Without ``offset_free`` the same object keeps only the commands on their way (for the dead time)
and, with a servo model and a plant that does not report its angle, the servo's angle predicted
from those commands.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_discrete_are

from .discretize import hold
from .models import vhs

#: The dynamic body rows a disturbance acts on, by state: (name, unit).
ROWS = {"v_y": ("lateral", "m/s^2"), "r": ("yaw", "rad/s^2"), "phi_dot": ("roll", "rad/s^2")}
#: Model states that are pose kinematics (measured directly; no disturbance, not filtered).
POSE = ("y", "e_y", "e_psi")
#: Defaults of ``MPCSettings.disturbance_noise``: per-sample standard deviations of the disturbances'
#: random walk (lateral [m/s^2], yaw [rad/s^2], roll [rad/s^2], each wheel [rad/s^2]).  Chosen with
#: ``latstab stability`` on the road-car scenarios (BENCHMARKS.md, "Offset-free tracking").
DISTURBANCE_NOISE = (0.01, 0.002, 0.01, 1.0)
#: Default ``MPCSettings.state_noise``: per-sample standard deviation of the model's prediction error
#: on each filtered state (its SI unit).
STATE_NOISE = 1e-4
#: Default ``MPCSettings.measurement_noise``: standard deviation of each measured state (its SI unit).
MEASUREMENT_NOISE = 1e-3


def disturbance_names(states: tuple) -> tuple:
    """The disturbances of a model (see the module card), in order."""
    out = [ROWS[s][0] for s in ("v_y", "r", "phi_dot") if s in states]
    out += [f"wheel_{s.removeprefix('omega_')}" for s in states if s.startswith("omega_")]
    return tuple(out)


@lru_cache(maxsize=64)
def disturbance_columns(states: tuple, roll_sign: float) -> np.ndarray:
    """E_d (n, n_d): each disturbance's column of the continuous model over ``states`` (the model's
    roll sign ``roll_sign`` turns the ISO roll acceleration into its phi_dot row); read-only."""
    names = disturbance_names(states)
    E = np.zeros((len(states), len(names)))
    for j, name in enumerate(names):
        if name.startswith("wheel_"):
            E[states.index(f"omega_{name.removeprefix('wheel_')}"), j] = 1.0
        else:
            row = next(s for s, (d, _) in ROWS.items() if d == name)
            E[states.index(row), j] = roll_sign if row == "phi_dot" else 1.0
    E.setflags(write=False)
    return E


def noise_of(names: tuple, noise: tuple) -> np.ndarray:
    """Per-disturbance standard deviations from ``disturbance_noise`` (lateral, yaw, roll, wheel)."""
    by = {"lateral": noise[0], "yaw": noise[1], "roll": noise[2]}
    return np.array([by.get(n, noise[3]) for n in names], float)


def roll_sign_of(p) -> float:
    """The model's roll sign (the VHS model's roll is the ISO roll's negative)."""
    return vhs.ROLL_SIGN if p.model == "vhs" else 1.0


def command_pieces(history: list, dead_time: float, dt: float, t_from: float, t_to: float) -> list:
    """[(duration [s], W)] of the actuation the actuators are given over [t_from, t_to) (times relative
    to this step's sample): a command sent at sample k + j acts from t_{k+j} + dead_time on.
    ``history[-1]`` is the command sent at the last sample (this step's W0), ``history[-2]`` the one
    before; a time before the oldest takes the oldest."""
    out, t = [], float(t_from)
    while t < t_to - 1e-12:
        j = math.floor((t - dead_time) / dt + 1e-9)       # the sample (relative to now) of the command acting
        end = min(t_to, (j + 1) * dt + dead_time)
        if j >= 0:
            raise ValueError("the command of this step is not known yet")
        if not end > t:
            raise ValueError(f"no progress over the commands at t = {t!r} s (dt {dt!r}, dead time {dead_time!r})")
        out.append((end - t, history[max(j, -len(history))]))
        t = end
    return out


def check_detectable(F: np.ndarray, C: np.ndarray, what: str = "the offset-free model") -> None:
    """Raise ValueError unless the pair (F, C) is detectable (PBH: every mode of F on or outside the
    unit circle is seen by C)."""
    n = F.shape[0]
    lam, vec = np.linalg.eig(F)
    for i, l in enumerate(lam):
        if abs(l) >= 1 - 1e-9:
            M = np.vstack([l * np.eye(n) - F, C])
            if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.abs(M).max())) < n:
                raise ValueError(f"{what} is not detectable: its mode at {l:.6g} is not seen by the measured states "
                                 "(add a measured state, or drop a disturbance)")


def estimator_for(p, settings) -> "StateEstimator | None":
    """What a controller of these settings carries between steps: a :class:`StateEstimator` for offset-free
    tracking, a servo model or a dead time; None otherwise (nothing to carry)."""
    if settings.offset_free or settings.steer_time_constant or settings.dead_time:
        return StateEstimator(p, settings)
    return None


class StateEstimator:
    """What an MPC remembers between steps: the commands on their way, the servo's angle and, with
    ``offset_free``, the Kalman filter of the body, the servo and the disturbances (module card).

    Parameters
    ----------
    p : VehicleParams
        The controller's vehicle.
    settings : MPCSettings
        Its dead time, servo model, noise levels and whether the disturbances are estimated.
    """

    def __init__(self, p, settings):
        self.p, self.settings = p, settings
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next step starts from its measurement, with no disturbance."""
        self.history = []          # the commands sent, oldest first (W0 of each step)
        self.z = None              # the filter's estimate [body and servo states, disturbances]
        self.P = None              # its covariance
        self.servo = None          # the servo angles predicted from the commands (no filter)
        self.names = ()            # the disturbances' names
        self._layouts = {}         # what the filter takes from the model's states alone, per layout
        self._keep = int(math.ceil(self.settings.dead_time / self.settings.dt - 1e-12)) + 2

    # --- what a step reads --------------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray | None:
        """The disturbance estimate (``names`` order), or None without the filter."""
        return None if self.z is None or not self.settings.offset_free else self.z[-len(self.names):].copy()

    def pending(self) -> list:
        """[(duration, W)]: what the actuators are given over this step's dead time (after :meth:`update`)."""
        return command_pieces(self.history, self.settings.dead_time, self.settings.dt, 0.0, self.settings.dead_time)

    def update(self, lm, x_meas: np.ndarray, W0: np.ndarray, bank: float, kappa: float,
               servo_measured: bool, zoh=None) -> tuple[np.ndarray, np.ndarray | None]:
        """This step's estimate of the model state and the disturbances.

        Parameters
        ----------
        lm : LinearModel
            The step's continuous model (vehicle and servo states), linearized at the measurement.
        x_meas : ndarray (n,)
            The measured model state (the servo's angle: measured, or W0's where not reported).
        W0 : ndarray (8,)
            The command sent at the last sample.
        servo_measured : bool
            Whether the plant reported the servo's angle.

        Returns
        -------
        (x, d) : the model state to plan from (n,) and the disturbances (None without the filter).
        """
        s = self.settings
        self.history.append(np.array(W0, float))
        del self.history[:-self._keep]
        states = lm.states
        servo = np.array([i for i, n in enumerate(states) if n.startswith("servo_")], dtype=int)
        x = np.array(x_meas, float)
        if not s.offset_free:
            if servo.size and not servo_measured:
                x[servo] = self._servo_open_loop(lm, servo, x[servo])
            return x, None
        return self._filter(lm, x, servo, bank, kappa, servo_measured, zoh)

    # --- internals ---------------------------------------------------------------------------
    def _servo_open_loop(self, lm, servo, measured):
        """The servo angles moved over the last sample by the commands it was given (exact)."""
        if self.servo is None:
            self.servo = measured.copy()
            return self.servo.copy()
        tau = self.settings.steer_time_constant
        select = np.asarray(lm.E[servo], float) * tau           # E's servo rows are S / tau: S W is the target
        delta = self.servo.copy()
        for span, W in command_pieces(self.history, self.settings.dead_time, self.settings.dt, -self.settings.dt, 0.0):
            c = select @ W
            delta = c + (delta - c) * math.exp(-span / tau)
        self.servo = delta
        return delta.copy()

    def _layout(self, states: tuple, servo_measured: bool) -> tuple:
        """(body and servo rows, pose rows, names, E_d's rows, C, which of them are measured, Q_w, R_v) of
        a model's states, built once."""
        key = (states, servo_measured)
        hit = self._layouts.get(key)
        if hit is None:
            s = self.settings
            keep = np.array([i for i, n in enumerate(states) if n not in POSE], dtype=int)     # body and servo
            pose = np.array([i for i, n in enumerate(states) if n in POSE], dtype=int)
            names = disturbance_names(states)
            Ed = disturbance_columns(states, roll_sign_of(self.p))[keep]
            nb, nd = keep.size, len(names)
            measured = np.array([j for j, i in enumerate(keep) if servo_measured or not states[i].startswith("servo_")],
                                dtype=int)
            C = np.zeros((measured.size, nb + nd))
            C[np.arange(measured.size), measured] = 1.0
            noise = noise_of(names, s.disturbance_noise)
            Qw = np.diag(np.concatenate([np.full(nb, s.state_noise ** 2), noise ** 2]))
            Rv = np.eye(measured.size) * s.measurement_noise ** 2
            hit = self._layouts[key] = (keep, pose, names, Ed, C, measured, Qw, Rv)
        return hit

    def _filter(self, lm, x, servo, bank, kappa, servo_measured, zoh):
        s = self.settings
        keep, pose, names, Ed, C, measured, Qw, Rv = self._layout(lm.states, servo_measured)
        nb, nd = keep.size, len(names)
        const = (lm.D + lm.C_phi * bank + lm.C_kappa * kappa)[keep]
        if pose.size:
            const = const + lm.A[np.ix_(keep, pose)] @ x[pose]     # the pose's pull on the body (0 in these models)
        Az = np.zeros((nb + nd, nb + nd))
        Az[:nb, :nb], Az[:nb, nb:] = lm.A[np.ix_(keep, keep)], Ed
        y = x[keep][measured]
        if self.z is None or self.z.size != nb + nd:
            F = hold(Az, np.zeros((nb + nd, 0)), s.dt, "zoh", zoh)[0]
            check_detectable(F, C)
            self.names = names
            self.P = solve_discrete_are(F.T, C.T, Qw, Rv)            # the steady prior covariance
            z_prior = np.concatenate([x[keep], np.zeros(nd)])
        else:
            z_prior, F = self.z.copy(), np.eye(nb + nd)
            for span, W in command_pieces(self.history, s.dead_time, s.dt, -s.dt, 0.0):
                g = np.concatenate([lm.E[keep] @ W + const, np.zeros(nd)])
                Phi, gd = hold(Az, g[:, None], span, "zoh", zoh)
                z_prior = Phi @ z_prior + gd[:, 0]
                F = Phi @ F
            self.P = F @ self.P @ F.T + Qw
        S = C @ self.P @ C.T + Rv
        K = np.linalg.solve(S, C @ self.P).T
        self.z = z_prior + K @ (y - C @ z_prior)
        self.P = (np.eye(nb + nd) - K @ C) @ self.P
        out = x.copy()
        out[keep] = self.z[:nb]
        return out, self.z[nb:].copy()

    # --- the loop's state, for linearizing a closed loop (comparison.stability) ----------------
    def loop_state(self) -> np.ndarray:
        """Everything this object carries from step to step that moves with the loop, as one vector
        (the covariance is left out: it converges, and at a steady state its change has no effect)."""
        parts = [np.concatenate(self.history) if self.history else np.zeros(0)]
        parts.append(self.z if self.z is not None else np.zeros(0))
        parts.append(self.servo if self.servo is not None else np.zeros(0))
        return np.concatenate(parts)

    def set_loop_state(self, v: np.ndarray) -> None:
        """The inverse of :meth:`loop_state` (same layout as the state it came from)."""
        v = np.asarray(v, float)
        k = 8 * len(self.history)
        self.history = [v[i:i + 8].copy() for i in range(0, k, 8)]
        at = k
        if self.z is not None:
            self.z = v[at:at + self.z.size].copy()
            at += self.z.size
        if self.servo is not None:
            self.servo = v[at:at + self.servo.size].copy()
