"""The plant interface: what a closed loop needs of any vehicle simulation.

Model card
----------
A plant is any object with these members (latstab's own :class:`vehicle.plant.Plant`
and the CommonRoad models of :mod:`vehicle.commonroad_plant` are two implementations;
a user's class given as ``module:attr`` is a third):

``name`` : str
    Shown in tables and ``.attrs["plant"]``.
``reset(start, env) -> state``
    The plant's own state (any 1-D float array) at t = 0 from a :class:`Start`.
``step(state, command, dt, env) -> state``
    Advance by ``dt`` [s] with ``command`` held: 8 values in ``ACTUATORS`` order,
    ``torque_fl, steer_fl, torque_fr, steer_fr, torque_rl, steer_rl, torque_rr,
    steer_rr`` [N m, rad], the wheel torques and road-wheel steer angles latstab's
    controllers command.  A plant that cannot apply some of them (CommonRoad takes a
    steering velocity and one acceleration) maps them and documents how.
``measure(state) -> dict``
    The measured motion under the names of :data:`MEASURED` (and ``omega_fl..omega_rr``
    [rad/s] where the plant has wheel speeds; a controller of the general EV needs them).
``report(state, command, env) -> dict``
    Tire diagnostics for the metrics under the names of :data:`REPORTED`.  A value the
    plant cannot compute is left out or NaN: it is then marked missing in the metrics,
    never 0.

Optional members:

``actuated`` : tuple of str
    The entries of ``ACTUATORS`` the plant applies (default: all eight).  A scenario whose
    controller commands another one (wheel torques on a plant that takes one acceleration)
    is refused before the run, with the reason.
``reports_actuation`` : bool
    ``measure`` also returns ``actuation``: the 8 actuator positions (ACTUATORS order) the
    wheels hold now, behind the plant's own servo.  Such a plant brings its own actuators: a
    scenario's non-ideal ``[actuators]`` is not put in front of it a second time.

``latstab plant-check`` (:mod:`vehicle.conformance`) drives a plant through manoeuvres of its
own and checks these conventions from its outputs; run it on an adapter before trusting it.

Conventions (ISO 8855; every plant reports in them, whatever it uses inside)
---------------------------------------------------------------------------
* ``x, y`` [m]: position in the road plane of the point whose velocity is (u, v_y);
  ``psi`` [rad]: heading, counter-clockwise positive.
* ``u, v_y`` [m/s]: velocity along and across the car (``v_y`` positive to the
  left) of the vehicle reference point: the point on the roll axis below the sprung
  mass's CoG, which moves with the axles (the tires' slip angles see it), not the
  rolling body.  ``r`` [rad/s]: yaw rate, positive turning left.
* ``phi`` [rad]: body roll relative to the road, positive with the right side down
  (a left turn rolls the body positive); ``phi_dot`` [rad/s].
* Wheels: ``fl, fr, rl, rr`` = front left, front right, rear left, rear right, left
  being +y.  Slip angle ``alpha_i`` [rad] = delta_i - atan(v_wy/v_wx): positive
  when the tire pushes the car left.  ``F_y_i`` [N]: lateral force in the wheel
  frame, positive left; ``F_z_i`` [N]: normal load; ``sigma_i`` [-]: slip ratio
  (R_w omega - v_wx)/v_wx.  ``RI`` [-]: (F_z,right - F_z,left)/(m g).

Divergence
----------
:func:`divergence` says why a measured state ends a run: a value that is not finite,
a spin (side-slip |atan(v_y/u)| beyond :data:`SPIN_SIDESLIP`, or a yaw rate beyond
:data:`SPIN_YAW_RATE`), or a speed below the models' 1 m/s.  The closed loop then
stops with status ``diverged`` and the step it happened at.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .derived import MIN_SPEED
from .geometry import ACTUATORS, WHEELS

#: The measured motion every plant reports (ISO 8855, SI units; see the module card).
MEASURED = ("x", "y", "psi", "u", "v_y", "r", "phi", "phi_dot")
#: Wheel speeds [rad/s], reported by plants that have them.
WHEEL_SPEEDS = tuple(f"omega_{w}" for w in WHEELS)
#: The per-wheel and body diagnostics the metrics read (missing ones are NaN).
REPORTED = tuple(f"{q}_{w}" for q in ("alpha", "F_z", "F_y", "sigma") for w in WHEELS) + ("RI",)

#: Side-slip [rad] beyond which the car is spinning: 0.5 rad (29 deg).  Road cars stay below
#: about 0.1 rad; a banked race line at the tire limit below 0.2 rad.
SPIN_SIDESLIP = 0.5
#: Yaw rate [rad/s] beyond which the car is spinning (3 rad/s is a 1 g turn at 3.3 m/s).
SPIN_YAW_RATE = 3.0


@dataclass(frozen=True, kw_only=True)
class Start:
    """How a scenario starts: at the origin, heading ``psi`` [rad], speed ``speed`` [m/s].

    Attributes
    ----------
    speed : float
        Longitudinal speed u [m/s].
    v_y, r, phi : float
        Lateral velocity [m/s], yaw rate [rad/s] and roll [rad] (ISO) of the start trim.
    psi : float
        Heading [rad] (the crab angle on a bank).
    steer : float
        Front road-wheel steer [rad] the start trim holds.
    omega : float or None
        Wheel speeds [rad/s] (None: rolling without slip, u/R_w).
    torque : tuple of 4 float
        Initial wheel torques [N m].
    """

    speed: float
    v_y: float = 0.0
    r: float = 0.0
    phi: float = 0.0
    psi: float = 0.0
    steer: float = 0.0
    omega: float | None = None
    torque: tuple = (0.0, 0.0, 0.0, 0.0)


def divergence(measured: dict) -> str:
    """Why a measured state ends the run ("" while it does not)."""
    bad = [k for k in MEASURED if not math.isfinite(float(measured.get(k, math.nan)))]
    if bad:
        return f"state not finite ({', '.join(bad)})"
    u, v_y, r = float(measured["u"]), float(measured["v_y"]), float(measured["r"])
    if u < MIN_SPEED:
        return f"speed {u:.3g} m/s below {MIN_SPEED} m/s"
    beta = math.atan2(v_y, u)
    if abs(beta) > SPIN_SIDESLIP:
        return f"spin: side-slip {beta:.3f} rad beyond {SPIN_SIDESLIP} rad"
    if abs(r) > SPIN_YAW_RATE:
        return f"spin: yaw rate {r:.3f} rad/s beyond {SPIN_YAW_RATE} rad/s"
    return ""


def check_plant(plant, where: str = "plant") -> None:
    """Raise ValueError naming what a plant object lacks of the interface."""
    missing = [m for m in ("reset", "step", "measure", "report") if not callable(getattr(plant, m, None))]
    if missing:
        raise ValueError(f"{where}: {type(plant).__name__} lacks {', '.join(missing)} of the plant interface "
                        "(reset, step, measure, report; see vehicle.plant_interface)")
    actuated = getattr(plant, "actuated", ACTUATORS)
    if not (isinstance(actuated, tuple) and set(actuated) <= set(ACTUATORS)):
        raise ValueError(f"{where}: {type(plant).__name__}.actuated must be a tuple of names from {ACTUATORS}, "
                         f"got {actuated!r}")


def actuated(plant) -> tuple:
    """The actuators a plant applies (its ``actuated``, else all eight)."""
    return tuple(getattr(plant, "actuated", ACTUATORS))


def check_actuated(plant, commanded, who: str) -> None:
    """Raise ValueError when ``commanded`` (actuator names a controller changes) holds one the plant
    cannot apply."""
    missing = [a for a in commanded if a not in actuated(plant)]
    if missing:
        name = getattr(plant, "name", type(plant).__name__)
        raise ValueError(f"plant {name!r} cannot apply {', '.join(missing)} (it applies {', '.join(actuated(plant))}); "
                         f"{who} commands them")
