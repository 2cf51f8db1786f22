"""Real actuators in front of any plant: steering servo (dead time, first-order lag, rate limit) and
wheel-torque lag.

Model card
----------
:class:`Actuators` (a scenario's ``[actuators]`` table; all zero or infinite: ideal, the paper's
case) and :class:`ActuatedPlant`, which puts them in front of any plant of the interface
(:mod:`vehicle.plant_interface`).  Per road wheel, with the command c(t) the controller sent:

* dead time T_d [s]: the servo sees c(t - T_d) (commands are held between samples, so within a
  sample the target switches from the previous command to the new one at T_d after the sample);
* steering servo: delta_dot = clip((c(t - T_d) - delta)/tau, -rate, rate), with time constant
  tau [s] (0: it follows at the rate limit) and rate limit ``steer_rate_max`` [rad/s]
  (inf: none; a rate limit alone, tau = 0, turns at the limit until the target is reached);
* wheel torque: Q_dot = (c(t - T_d) - Q)/tau_Q (0: applied at once).

The servo is integrated exactly over substeps of at most ``max_step`` [s], the inner plant stepped
with the actuator's mean over each substep.  The state is the inner plant's, then the 8 actuator
positions, then the delay line: the commands still on their way (``ceil(T_d/dt)`` of them).
``measure`` adds ``actuation`` (the 8 positions: what the wheels do now, ACTUATORS order; an inner
plant's own where it reports one, as CommonRoad's servo does), which a controller with a servo model
reads as the servo's angle (a rate-aware one without it plans its first steer rate from it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import ACTUATORS, STEER_RATE_LIMIT

_STEER = np.array([i for i, a in enumerate(ACTUATORS) if a.startswith("steer_")])
_TORQUE = np.array([i for i, a in enumerate(ACTUATORS) if a.startswith("torque_")])


@dataclass(frozen=True, kw_only=True)
class Actuators:
    """Actuator dynamics of a scenario (defaults: ideal).

    Parameters
    ----------
    steer_time_constant : float
        Steering servo's first-order time constant [s] (0: none).
    steer_rate_max : float
        Road-wheel steering-rate limit [rad/s] (inf: none).
    steer_dead_time : float
        Dead time between a command and the servo [s] (also on the torques).
    torque_time_constant : float
        Wheel-torque first-order lag [s] (0: none).
    """

    steer_time_constant: float = 0.0
    steer_rate_max: float = math.inf
    steer_dead_time: float = 0.0
    torque_time_constant: float = 0.0

    def __post_init__(self):
        for name in ("steer_time_constant", "steer_dead_time", "torque_time_constant"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v <= 1.0):
                raise ValueError(f"actuators.{name} must be in [0, 1] s, got {v!r}")
        r = self.steer_rate_max
        if not (isinstance(r, (int, float)) and not isinstance(r, bool) and (0 < r <= STEER_RATE_LIMIT or r == math.inf)):
            raise ValueError(f"actuators.steer_rate_max must be in (0, {STEER_RATE_LIMIT:g}] rad/s (inf: none), got {r!r}")

    @property
    def ideal(self) -> bool:
        """No lag, no rate limit, no dead time: commands act at once."""
        return (self.steer_time_constant == 0 and math.isinf(self.steer_rate_max) and self.steer_dead_time == 0
                and self.torque_time_constant == 0)


def servo(delta: np.ndarray, target: np.ndarray, tau: float, rate: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(position after h [s], mean position over h) of rate-limited first-order servos, exactly.

    While |target - delta|/tau exceeds the rate the servo turns at the rate (a ramp); then it
    decays exponentially toward the target.  tau = 0: the ramp until the target is reached.
    """
    e0 = target - delta
    sgn = np.sign(e0)
    a0 = np.abs(e0)
    # the ramp lasts until the error is rate * tau (the lag then asks for less than the rate)
    knee = rate * tau if math.isfinite(rate) else 0.0
    t_ramp = np.where(a0 > knee, (a0 - knee) / rate if math.isfinite(rate) else 0.0, 0.0)
    t1 = np.minimum(t_ramp, h)
    # ramp part: error falls linearly
    a_ramp_end = a0 - rate * t1 if math.isfinite(rate) else a0
    area = (a0 + a_ramp_end) / 2 * t1            # integral of |error| over the ramp
    t2 = h - t1
    if tau > 0:
        decay = np.exp(-t2 / tau)
        a_end = a_ramp_end * decay
        area = area + a_ramp_end * tau * (1 - decay)
    else:
        a_end = np.where(t2 > 0, 0.0, a_ramp_end)
    end = target - sgn * a_end
    mean = target - sgn * area / h
    return end, mean


class ActuatedPlant:
    """Any plant with :class:`Actuators` in front of it (see the module card).

    Parameters
    ----------
    inner : plant
        A plant of the interface.
    actuators : Actuators
        The actuator dynamics.
    dt : float
        The closed loop's sample time [s] (the delay line is counted in samples).
    max_step : float
        Longest substep [s] of the servo integration.
    """

    def __init__(self, inner, actuators: Actuators, dt: float, max_step: float = 2.5e-3):
        self.inner, self.act, self.dt, self.max_step = inner, actuators, float(dt), float(max_step)
        self.n_delay = int(math.ceil(actuators.steer_dead_time / self.dt - 1e-12)) if actuators.steer_dead_time else 0
        self.name = f"{inner.name} + actuators"
        self._n_inner = None

    def reset(self, start, env=None):
        x = np.asarray(self.inner.reset(start, env), float)
        self._n_inner = x.size
        W = np.zeros(8)
        W[_STEER[:2]] = start.steer
        W[_TORQUE] = start.torque
        return np.concatenate([x, W, np.tile(W, self.n_delay)])

    def compose(self, inner_state, positions, pending) -> np.ndarray:
        """A state of this plant from the inner plant's state, the 8 actuator positions and the command
        every slot of the delay line holds (``pending``, 8 values)."""
        x = np.asarray(inner_state, float)
        self._n_inner = x.size
        return np.concatenate([x, np.asarray(positions, float), np.tile(np.asarray(pending, float), self.n_delay)])

    def _split(self, state):
        state = np.asarray(state, float)
        n = self._n_inner
        return state[:n], state[n:n + 8], state[n + 8:].reshape(self.n_delay, 8)

    def step(self, state, command, dt, env=None):
        x, W, queue = self._split(state)
        command = np.asarray(command, float)
        d = self.act.steer_dead_time
        # targets over the sample: the queue's oldest command until the dead time's remainder, then the next
        if self.n_delay:
            line = np.vstack([queue, command])                 # oldest first
            switch = d - (self.n_delay - 1) * dt               # in (0, dt]
            pieces = [(line[0], switch), (line[1], dt - switch)]
            queue = line[1:]
        else:
            pieces = [(command, dt)]
        for target, span in pieces:
            if span <= 1e-15:
                continue
            n = max(1, int(math.ceil(span / self.max_step - 1e-9)))
            h = span / n
            for _ in range(n):
                W_end, W_mean = W.copy(), W.copy()
                W_end[_STEER], W_mean[_STEER] = servo(W[_STEER], target[_STEER], self.act.steer_time_constant,
                                                      self.act.steer_rate_max, h)
                tq = self.act.torque_time_constant
                if tq > 0:
                    decay = math.exp(-h / tq)
                    e0 = target[_TORQUE] - W[_TORQUE]
                    W_end[_TORQUE] = target[_TORQUE] - e0 * decay
                    W_mean[_TORQUE] = target[_TORQUE] - e0 * tq * (1 - decay) / h
                else:
                    W_end[_TORQUE] = W_mean[_TORQUE] = target[_TORQUE]
                x = np.asarray(self.inner.step(x, W_mean, h, env), float)
                W = W_end
        return np.concatenate([x, W, queue.ravel()])

    #: ``measure`` returns ``actuation``
    reports_actuation = True

    @property
    def actuated(self) -> tuple:
        """What the inner plant applies."""
        return tuple(getattr(self.inner, "actuated", ACTUATORS))

    def measure(self, state):
        x, W, _ = self._split(state)
        out = dict(self.inner.measure(x))
        # an inner plant with its own servo (CommonRoad's) knows where the wheels are; else they hold W
        out["actuation"] = np.asarray(out["actuation"], float).copy() if "actuation" in out else W.copy()
        return out

    def report(self, state, command, env=None):
        x, W, _ = self._split(state)
        return self.inner.report(x, W, env)          # the tires see what the actuators do
