"""Plants and controllers that misbehave on purpose, for the boundary's tests (test_boundary.py).

``Faulty(scenario, vehicle, member=..., fault=..., at=K)`` is latstab's own plant with one member
going wrong from step ``at`` on (``reset``: at the start).  ``controller_<fault>`` factories give a
controller that holds the command at zero (a straight line is fine for a few steps) until its step
``at``, then misbehaves.  Each fault's expected outcome is written next to it (:data:`PLANT_FAULTS`,
:data:`CONTROLLER_FAULTS`): what the run's one line must say, independent of how latstab says it.
"""
from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np

from comparison.controllers import ControlStep
from comparison.plants import make_plant

#: How long a hanging call sleeps or spins [s]: far beyond the tests' --call-timeout.
HANG = 60.0


class PluginBug(RuntimeError):
    """The exception a faulty plug-in raises (its message must reach the run's line)."""


def _spin(seconds=HANG):
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:        # pure Python: only a signal stops it
        pass


def _sleep(seconds=HANG):
    time.sleep(seconds)


#: plant faults: member -> fault -> (what the member returns or does, words the one line must hold)
PLANT_FAULTS = {
    "reset": {
        "raise": (lambda x: (_ for _ in ()).throw(PluginBug("reset is broken")), "PluginBug: reset is broken"),
        "none": (lambda x: None, "returned None"),
        "nan": (lambda x: np.full_like(x, np.nan), "not finite"),
        "inf": (lambda x: np.where(np.arange(x.size) == 2, np.inf, x), "not finite at positions [2]"),
        "string": (lambda x: "state", "returned str"),
        "dict": (lambda x: {"x": 0.0}, "returned a dict"),
        "matrix": (lambda x: np.vstack([x, x]), "shape (2,"),
        "empty": (lambda x: np.zeros(0), "shape (0,)"),
        "objects": (lambda x: [object()] * 3, "1-D array of numbers"),
        "sleep": (lambda x: _sleep(), "no answer within"),
        "spin": (lambda x: _spin(), "no answer within"),
    },
    "measure": {
        "raise": (lambda m: (_ for _ in ()).throw(PluginBug("measure is broken")), "PluginBug: measure is broken"),
        "zero_division": (lambda m: 1 / 0, "ZeroDivisionError"),
        "none": (lambda m: None, "returned None"),
        "list": (lambda m: list(m.values()), "returned a list"),
        "no_phi": (lambda m: {k: v for k, v in m.items() if k != "phi"}, "no phi"),
        "no_x_y": (lambda m: {k: v for k, v in m.items() if k not in ("x", "y")}, "no x, y"),
        "phi_str": (lambda m: {**m, "phi": "0.0"}, "phi is str"),
        "phi_none": (lambda m: {**m, "phi": None}, "phi is None"),
        "phi_list": (lambda m: {**m, "phi": [0.0, 1.0]}, "phi is a list"),
        "u_bool": (lambda m: {**m, "u": True}, "u is bool"),
        "actuation_short": (lambda m: {**m, "actuation": np.zeros(4)}, "actuation must be 8 finite numbers"),
        "actuation_nan": (lambda m: {**m, "actuation": np.full(8, np.nan)}, "actuation must be 8 finite numbers"),
        "sleep": (lambda m: _sleep(), "no answer within"),
        "spin": (lambda m: _spin(), "no answer within"),
    },
    "step": {
        "raise": (lambda x: (_ for _ in ()).throw(PluginBug("step is broken")), "PluginBug: step is broken"),
        "value_error": (lambda x: (_ for _ in ()).throw(ValueError("my own ValueError")), "ValueError: my own ValueError"),
        "key_error": (lambda x: {}["missing"], "KeyError: 'missing'"),
        "none": (lambda x: None, "returned None"),
        "string": (lambda x: "next", "returned str"),
        "matrix": (lambda x: np.vstack([x, x]), "shape (2,"),
        "text": (lambda x: np.array([str(v) for v in x]), "1-D array of numbers"),
        "sleep": (lambda x: _sleep(), "no answer within"),
        "spin": (lambda x: _spin(), "no answer within"),
    },
    "report": {
        "raise": (lambda d: (_ for _ in ()).throw(PluginBug("report is broken")), "PluginBug: report is broken"),
        "none": (lambda d: None, "returned None"),
        "list": (lambda d: list(d.values()), "returned a list"),
        "value_str": (lambda d: {**d, "RI": "high"}, "RI is str"),
        "value_list": (lambda d: {**d, "alpha_fl": [1, 2]}, "alpha_fl is a list"),
        "sleep": (lambda d: _sleep(), "no answer within"),
    },
}


class Faulty:
    """latstab's plant with ``member`` going wrong (``fault`` of :data:`PLANT_FAULTS`) from step ``at``."""

    def __init__(self, scenario, vehicle, member="step", fault="raise", at=0):
        self._inner = make_plant(scenario, "latstab")
        self._fault = PLANT_FAULTS[member][fault][0]
        self.member, self.at, self.k = member, int(at), 0
        self.name = f"faulty {member} {fault}"

    def _now(self, member):
        return member == self.member and (member == "reset" or self.k >= self.at)

    def reset(self, start, env):
        x = self._inner.reset(start, env)
        return self._fault(np.asarray(x, float)) if self._now("reset") else x

    def measure(self, x):
        m = self._inner.measure(x)
        return self._fault(m) if self._now("measure") else m

    def report(self, x, command, env):
        d = self._inner.report(x, command, env)
        return self._fault(d) if self._now("report") else d

    def step(self, x, command, dt, env):
        x1 = self._inner.step(x, command, dt, env)
        out = self._fault(np.asarray(x1, float)) if self._now("step") else x1
        self.k += 1
        return out


class NoisyDivergence:
    """A plant whose phi turns NaN at step ``at`` (a divergence of the state, not the plug-in's error)."""

    def __init__(self, scenario, vehicle, at=3):
        self._inner, self.at, self.k, self.name = make_plant(scenario, "latstab"), int(at), 0, "nan later"

    def reset(self, start, env):
        return self._inner.reset(start, env)

    def measure(self, x):
        m = self._inner.measure(x)
        return {**m, "phi": np.nan} if self.k >= self.at else m

    def report(self, x, command, env):
        return self._inner.report(x, command, env)

    def step(self, x, command, dt, env):
        self.k += 1
        return self._inner.step(x, command, dt, env)


# --- controllers -----------------------------------------------------------------------------------

def _plain(cmd):
    return ControlStep(command=cmd)


class _Holder:
    """Zero command until step ``at``, then ``fault(cmd) -> return value`` (or an action)."""

    def __init__(self, fault, at):
        self.fault, self.at, self.k, self.name = fault, at, 0, "misbehaving"

    def step(self, x, W0, x_ref, **ref):
        cmd = np.zeros(8)
        k, self.k = self.k, self.k + 1
        return self.fault(cmd) if k >= self.at else _plain(cmd)


class _Attrs:
    """An object that is not a ControlStep but has its fields."""

    def __init__(self, **fields):
        self.__dict__.update(fields)


class EvilStr(Exception):
    """An exception whose message cannot be made (its __str__ raises)."""

    def __str__(self):
        raise RuntimeError("no message")


class NotAnException(BaseException):
    """A BaseException that is not an Exception."""


def _raise(exc):
    raise exc


class _Bomb:
    """A returned object whose command raises when it is read."""

    @property
    def command(self):
        raise RuntimeError("bomb")


#: controller faults: name -> (what step returns or does, words the one line must hold)
CONTROLLER_FAULTS = {
    "evil_str": (lambda c: _raise(EvilStr()), "EvilStr: <its message could not be made"),
    "memory_error": (lambda c: _raise(MemoryError()), "step: MemoryError"),
    "own_alarm_handler": (lambda c: (signal.signal(signal.SIGALRM, lambda *_: None), _spin()), "no answer within"),
    "timer_cancelled": (lambda c: (signal.setitimer(signal.ITIMER_REAL, 0), _spin()), "no answer within"),
    "negative_time": (lambda c: ControlStep(command=c, step_time=-5.0), "a time must be finite and >= 0"),
    "infinite_time": (lambda c: ControlStep(command=c, solve_time=np.inf), "a time must be finite and >= 0"),
    "bool_command": (lambda c: _plain(np.zeros(8, bool)), "not 8 numbers"),
    "command_raises": (lambda c: _Bomb(), "which raised RuntimeError when it was read: bomb"),
    "base_exception": (lambda c: _raise(NotAnException("not an Exception")), "NotAnException: not an Exception"),
    "generator_exit": (lambda c: _raise(GeneratorExit("closed")), "GeneratorExit: closed"),
    "sys_exit": (lambda c: sys.exit(3), "called sys.exit(3)"),
    "os_exit": (lambda c: os._exit(5), "its worker process ended"),      # (sweeps only: it ends the process)
    "sys_exit_0": (lambda c: sys.exit(0), "called sys.exit(0)"),
    "complex": (lambda c: _plain(c + 1j), "of complex128"),
    "text_command": (lambda c: _plain(np.array(["0"] * 8)), "of <U1"),
    "step_time_str": (lambda c: ControlStep(command=c, step_time="fast"), "its step_time is str"),
    "raise": (lambda c: (_ for _ in ()).throw(PluginBug("the solver blew up")), "PluginBug: the solver blew up"),
    "index_error": (lambda c: c[99], "IndexError"),
    "scalar": (lambda c: 0.1, "returned float 0.1"),
    "none": (lambda c: None, "returned None"),
    "ndarray": (lambda c: c, "returned an ndarray of shape (8,)"),
    "dict": (lambda c: {"command": c}, "make it ControlStep(**it)"),
    "tuple": (lambda c: (c, "optimal"), "returned a tuple"),
    "short": (lambda c: _plain(np.zeros(4)), "shape (4,)"),
    "long": (lambda c: _plain(np.zeros(9)), "shape (9,)"),
    "matrix": (lambda c: _plain(np.zeros((2, 8))), "shape (2, 8)"),
    "nan": (lambda c: _plain(np.where(np.arange(8) == 1, np.nan, c)), "not finite (steer_fl)"),
    "inf_torque": (lambda c: _plain(np.where(np.arange(8) == 0, np.inf, c)), "not finite (torque_fl)"),
    "huge_steer": (lambda c: _plain(np.where(np.arange(8) == 1, 1e30, c)), "steer_fl = 1e+30 rad is beyond"),
    "negative_steer": (lambda c: _plain(np.where(np.arange(8) == 1, -2.0, c)), "steer_fl = -2 rad is beyond"),
    "huge_torque": (lambda c: _plain(np.where(np.arange(8) == 4, 1e9, c)), "torque_rl = 1e+09 N m is beyond"),
    "command_str": (lambda c: _plain("left"), "not 8 numbers"),
    "command_none": (lambda c: _plain(None), "not 8 numbers"),
    "attrs_status_int": (lambda c: _Attrs(command=c, status=3), "its status is int"),
    "attrs_flags_str": (lambda c: _Attrs(command=c, flags="slack"), "its flags are str"),
    "attrs_time_str": (lambda c: _Attrs(command=c, solve_time="fast"), "its solve_time is str"),
    "sleep": (lambda c: _sleep(), "no answer within"),
    "spin": (lambda c: _spin(), "no answer within"),
}


def controller(fault, at=0):
    """A factory ``attr(scenario)`` for a controller with ``fault`` from step ``at``."""
    def factory(scenario):
        return _Holder(CONTROLLER_FAULTS[fault][0], at)
    return factory


# module:attr names for the CLI and the sweep (``tests.comparison.misbehaving:ctrl_raise_at_5``)
ctrl_raise_at_0 = controller("raise", 0)
ctrl_raise_at_5 = controller("raise", 5)
ctrl_scalar = controller("scalar", 0)
ctrl_none = controller("none", 2)
ctrl_ndarray = controller("ndarray", 0)
ctrl_short = controller("short", 1)
ctrl_huge = controller("huge_steer", 3)
ctrl_sleep = controller("sleep", 2)
ctrl_spin = controller("spin", 2)
ctrl_sys_exit = controller("sys_exit", 2)
ctrl_os_exit = controller("os_exit", 2)


class _Interrupting(_Holder):
    def __init__(self, scenario):
        super().__init__(lambda c: _raise(KeyboardInterrupt()), 2)


#: raises KeyboardInterrupt at step 2: in a sweep's worker thread that is the plug-in's error (no
#: Ctrl-C reaches a worker's thread); in the main thread it is an interrupt
ctrl_keyboard_interrupt = _Interrupting


def ctrl_factory_raises(scenario):
    raise PluginBug("cannot build the controller")


def ctrl_factory_none(scenario):
    return None


class NoKeywords:
    """A step that takes no keyword arguments (the loop passes bank, kappa, ...): refused up front."""

    def __init__(self, scenario):
        self.name = "no-keywords"

    def step(self, x, W0, x_ref):
        return _plain(np.zeros(8))


class NoProblem:
    """A fine controller that exposes no problem (crosscheck: 'not exposed')."""

    def __init__(self, scenario):
        self.name = "no-problem"

    def step(self, x, W0, x_ref, **ref):
        return _plain(np.zeros(8))


class WrongProblem(NoProblem):
    """Exposes a dict as its problem (crosscheck: 'not exposed', with the reason)."""

    def step(self, x, W0, x_ref, **ref):
        return ControlStep(command=np.zeros(8), problem={"A": 1}, u_plan=np.zeros(3))


class HalfPlant:
    """A plant with a reset and nothing else: refused before the run."""

    def __init__(self, scenario, vehicle):
        self.name = "half"

    def reset(self, start, env):
        return [0.0]


def plant_factory_raises(scenario, vehicle):
    raise PluginBug("cannot build the plant")


def plant_factory_none(scenario, vehicle):
    return None
