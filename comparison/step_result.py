"""What a controller returns from one step (:class:`ControlStep`), in a module of its own so that the
boundary that checks it (:mod:`comparison.boundary`) and the controllers that make it
(:mod:`comparison.controllers`, which re-exports it) need not import each other."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ControlStep:
    """What a controller did in one step."""

    command: np.ndarray
    status: str = "optimal"
    solve_time: float = np.nan
    step_time: float = np.nan
    iterations: int = 0
    problem: object = field(repr=False, default=None)
    u_plan: np.ndarray = field(repr=False, default=None)
    cost: float = np.nan
    flags: tuple = ()
    message: str = ""
    #: how the realtime QP was solved (``unconstrained``, ``dual``, ``active-set``, ``hard``, ``soft``,
    #: ``rescue``, ``fallback``; see realtime.chain.SolveChain); empty for the reference controllers
    phase: str = ""
    #: offset-free estimate (lateral [m/s^2], yaw [rad/s^2] acceleration), or None
    disturbance: np.ndarray = None
    #: the NMPC's plan defect (reference.nmpc.plan_defect: the plan against its inputs re-simulated, relative
    #: to the states' scales at the car's limits); NaN for controllers without a transcription
    defect: float = np.nan
    #: the NMPC's transcription grid that gave the plan ("1x3": elements x collocation points per sample)
    plan_grid: str = ""
