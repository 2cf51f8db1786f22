"""The boundary around code a run calls into: plants, controllers and their factories.

Model card
----------
Every call a closed loop makes into a plant (``reset``, ``measure``, ``step``, ``report``), a
controller (``step``) or their factories goes through :meth:`Boundary.call`:

* an exception inside the call becomes a :class:`CallFailed` naming the step, the plug-in, the
  member called and the plug-in's own message, in one line; its traceback is kept on the error
  (``traceback_text``) for the run's log file, not printed;
* a call that runs longer than the time limit (``timeout`` [s], ``--call-timeout``; default
  :data:`DEFAULT_TIMEOUT`, far above any shipped plug-in's slowest step, the NMPC rebuilding for
  a new bank) is stopped the same way: ``timed out at step K in plant 'mod:attr'.step``;
* what the call returns is checked by the ``check`` callable the caller gives (type, shape,
  finiteness, names): a wrong return is a :class:`CallFailed` too, with what was expected.

How a call is stopped.  In the main thread a real-time interval timer (``signal.setitimer``)
raises :class:`CallTimeout` in the call, which interrupts Python code and blocking waits alike
(``time.sleep``, a lock, a socket).  In another thread (a sweep's Dask worker runs its tasks in
one) a watchdog thread raises it asynchronously in the calling thread, which stops Python code;
a call blocked inside C past the limit plus :data:`GRACE` [s] cannot be stopped there, and the
watchdog then calls the ``on_stuck`` callback the caller gave (a sweep worker writes the run's
row and ends the worker process, whose task is then not retried).  :class:`CallTimeout` derives
from BaseException, so a plug-in's ``except Exception`` does not swallow it.
"""
from __future__ import annotations

import ctypes
import math
import signal
from _signal import getsignal as _getsignal
import threading
import time
import traceback

#: The default time limit of one call into a plant or controller [s] (``--call-timeout``).  The
#: slowest shipped calls are the NMPC's rebuild for a new bank (about 15 s on the ovals) and a
#: CFTOC's first Pyomo build (a few seconds).
DEFAULT_TIMEOUT = 300.0
#: How long past its limit a call blocked in C (outside the main thread) is given before the
#: watchdog's ``on_stuck`` [s].
GRACE = 5.0


class CallTimeout(BaseException):
    """Raised inside a call that ran past its time limit (see the module card)."""


class CallFailed(ValueError):
    """A call into a plug-in raised, ran past its time limit or returned something wrong.

    Attributes: ``step`` (the closed loop's step, or None before the first), ``who`` (the
    plug-in, e.g. ``plant 'my_plant:MyPlant'``), ``member`` (``step``, ``reset``, ...),
    ``reason`` (the plug-in's own message, or what was wrong with its return), ``timed_out``
    and ``traceback_text`` (for the run's log); ``original``: the exception the plug-in raised."""

    original = None

    def __init__(self, who: str, member: str, reason: str, step=None, timed_out: bool = False,
                 traceback_text: str = ""):
        self.who, self.member, self.reason, self.step = who, member, reason, step
        self.timed_out, self.traceback_text = timed_out, traceback_text
        super().__init__(self.line())

    def line(self) -> str:
        at = f" at step {self.step}" if self.step is not None else ""
        what = "timed out" if self.timed_out else "error"
        return f"{what}{at} in {self.who}.{self.member}: {' '.join(str(self.reason).split())}"

    def __reduce__(self):           # a sweep worker sends it to the client
        return (CallFailed, (self.who, self.member, self.reason, self.step, self.timed_out, self.traceback_text))


def check_timeout(value, option: str = "--call-timeout") -> float:
    """A time limit [s]: a positive finite number (None: the default)."""
    if value is None:
        return DEFAULT_TIMEOUT
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{option}: {value!r} is not a number of seconds") from None
    if not (math.isfinite(t) and 0 < t <= MAX_TIMEOUT):
        raise ValueError(f"{option}: {value!r} must be a number of seconds in (0, {MAX_TIMEOUT:g}]")
    return t


#: The longest time limit [s] (a week; the system's timers take no more)
MAX_TIMEOUT = 604800.0


class _Watchdog:
    """One daemon thread that stops calls of other threads past their deadline (module card).

    Arming a call wakes the thread only when the call's first event comes before the thread's next
    wake: with one time limit for every call that is only the first call (a wake per call made each
    call cost about 8 us, the thread taking the interpreter's lock)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._calls: dict = {}          # token -> [thread id, deadline, on_stuck, raised]
        self._next = 0
        self._thread = None
        self._pid = None                # the process the thread runs in (a forked child starts its own)
        self._until = math.inf          # when the thread wakes next, unless woken

    def arm(self, seconds: float, on_stuck, interrupt: bool = True) -> int:
        """Watch the calling thread: past ``seconds`` raise CallTimeout in it (``interrupt``), and
        GRACE seconds later call ``on_stuck`` (in a thread of its own) if the call is still running."""
        import os
        deadline = time.monotonic() + seconds
        first = deadline if interrupt else deadline + GRACE
        with self._lock:
            self._next += 1
            token = self._next
            self._calls[token] = [threading.get_ident(), deadline, on_stuck, not interrupt]
            if self._pid != os.getpid():
                self._pid, self._until = os.getpid(), math.inf
                self._thread = threading.Thread(target=self._run, name="latstab-call-watchdog", daemon=True)
                self._thread.start()
            wake = first < self._until
            if wake:
                self._until = first
        if wake:
            self._wake.set()
        return token

    def disarm(self, token: int) -> None:
        with self._lock:
            self._calls.pop(token, None)

    def _run(self) -> None:
        while True:
            with self._lock:
                now = time.monotonic()
                for token, c in list(self._calls.items()):
                    if not c[3] and now >= c[1]:
                        c[3] = True
                        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(c[0]), ctypes.py_object(CallTimeout))
                    elif c[3] and now >= c[1] + GRACE and c[2] is not None:
                        stuck, c[2] = c[2], None
                        threading.Thread(target=stuck, daemon=True).start()
                due = [c[1] if not c[3] else c[1] + GRACE for c in self._calls.values()
                       if not c[3] or c[2] is not None]
                self._until = min(due) if due else math.inf
                self._wake.clear()
            wait = max(0.01, self._until - time.monotonic()) if due else None
            self._wake.wait(wait)


_WATCHDOG = _Watchdog()


def _fire(signum, frame):
    raise CallTimeout


class Boundary:
    """Calls into plug-ins with a time limit and checked returns (see the module card).

    ``timeout``: the limit of each call [s]; ``on_stuck``: called with the :class:`CallFailed` (in
    another thread) when a call outside the main thread is still blocked ``GRACE`` seconds past it.
    Use it as a context manager: in the main thread it holds SIGALRM's handler while open."""

    def __init__(self, timeout: float | None = None, on_stuck=None):
        self.timeout = check_timeout(timeout)
        self.on_stuck = on_stuck
        self.step = None            # the closed loop's step, for the messages
        self._previous = None       # SIGALRM's handler before this boundary took it
        self._main = False

    def __enter__(self):
        self._main = threading.current_thread() is threading.main_thread()
        if self._main:
            self._previous = signal.signal(signal.SIGALRM, _fire)
        return self

    def __exit__(self, *exc):
        if self._main:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._previous if self._previous is not None else signal.SIG_DFL)
            self._main = False
        return False

    def _stuck(self, who: str, member: str, why: str):
        """The error of this step's call still running past its limit, made when the watchdog needs it."""
        step = self.step
        return lambda: CallFailed(who, member, f"no answer within {self.timeout:g} s (--call-timeout); {why}",
                                  step, True)

    def call(self, who: str, member: str, fn, /, *args, check=None, **kwargs):
        """``fn(*args, **kwargs)`` inside the boundary; ``check(value) -> value`` raises ValueError
        (or TypeError) with what is wrong with the return."""
        if not self._main and threading.current_thread() is threading.main_thread():
            with self:          # called outside a ``with``: hold the handler for this call
                return self.call(who, member, fn, *args, check=check, **kwargs)
        try:
            if self._main:
                # the timer's signal stops Python code and blocking waits; a call blocked in compiled
                # code past the limit and GRACE is ended by the watchdog with one line (_stuck_main)
                # (and 1 s after the timer, in case the plug-in took the timer's signal over, the watchdog
                # raises in Python code as in a worker thread)
                stuck = self._stuck(who, member, "it is blocked in compiled code and could not be stopped")
                token = _WATCHDOG.arm(self.timeout + 1.0, lambda: _stuck_main(stuck(), self.on_stuck))
                signal.setitimer(signal.ITIMER_REAL, self.timeout)
                try:
                    value = fn(*args, **kwargs)
                finally:
                    left = signal.setitimer(signal.ITIMER_REAL, 0.0)[0]
                    _WATCHDOG.disarm(token)
                    taken = _getsignal(signal.SIGALRM) is not _fire     # (signal.getsignal's enum costs 4 us)
                    if taken:
                        signal.signal(signal.SIGALRM, _fire)
                if taken or left == 0.0:
                    raise CallFailed(who, member, "it took over or cancelled the call's timer (SIGALRM, "
                                     "setitimer), which --call-timeout needs", self.step)
            else:
                stuck = self._stuck(who, member, "it could not be stopped")
                token = _WATCHDOG.arm(self.timeout, None if self.on_stuck is None else lambda: self.on_stuck(stuck()))
                try:
                    value = fn(*args, **kwargs)
                finally:
                    _WATCHDOG.disarm(token)
        except CallTimeout:
            raise CallFailed(who, member, f"no answer within {self.timeout:g} s (--call-timeout)", self.step,
                             timed_out=True, traceback_text=traceback.format_exc()) from None
        except CallFailed as exc:          # a check inside the call (crosscheck's recorder): this step's
            if exc.step is None:
                exc.step = self.step
                exc.args = (exc.line(),)
            raise
        except KeyboardInterrupt:
            if self._main:                 # Ctrl-C: the run is interrupted, as anywhere else
                raise
            err = CallFailed(who, member, "KeyboardInterrupt raised by the plug-in", self.step,
                             traceback_text=traceback.format_exc())
            raise err from None
        except BaseException as exc:  # noqa: BLE001 - the plug-in's own failure (sys.exit too), reported as such
            text = _safe_str(exc)
            what = (f"called sys.exit({'' if exc.code is None else exc.code if isinstance(exc.code, int) else repr(exc.code)})"
                    if isinstance(exc, SystemExit) else f"{type(exc).__name__}: {text}" if text else type(exc).__name__)
            err = CallFailed(who, member, what, self.step, traceback_text=_safe_traceback())
            err.original = exc
            raise err from None
        if check is None:
            return value
        try:
            return check(value)
        except (ValueError, TypeError) as exc:
            raise CallFailed(who, member, f"returned {_describe(value)}: {exc}", self.step) from None
        except Exception as exc:  # noqa: BLE001 - the returned object itself raised while it was read
            raise CallFailed(who, member, f"returned {_describe(value)}, which raised {type(exc).__name__} when it "
                             f"was read: {_safe_str(exc)}", self.step, traceback_text=_safe_traceback()) from None


def _real_array(value):
    """``value`` as a float array when it holds real numbers (ints or floats); TypeError for text,
    complex (its imaginary part would be dropped), bool, None or objects."""
    import numpy as np
    if value is None or isinstance(value, (str, bytes)):
        raise TypeError
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":
        raise TypeError
    return raw.astype(float)


def _safe_str(value) -> str:
    """``str(value)``, or what it is when its ``__str__`` itself fails."""
    try:
        return str(value)
    except BaseException:  # noqa: BLE001 - a plug-in's exception whose message cannot be made
        return f"<its message could not be made: {type(value).__name__}.__str__ raised>"


def _safe_traceback() -> str:
    try:
        return traceback.format_exc()
    except BaseException:  # noqa: BLE001
        return "(the traceback could not be formatted)\n"


def _stuck_main(err: "CallFailed", on_stuck) -> None:
    """A call in the main thread still blocked in compiled code GRACE seconds past its limit: the one
    line on stderr, then the caller's ``on_stuck`` (a sweep's note), or the process ends (exit 1)."""
    import os
    import sys
    print(f"latstab: {err.line()}; the process is ended", file=sys.stderr, flush=True)
    if on_stuck is not None:
        on_stuck(err)
    os._exit(1)


def _describe(value) -> str:
    """A short description of a returned value for a message."""
    try:
        return _describe_unsafe(value)
    except Exception:  # noqa: BLE001 - a value that raises when looked at
        return f"a {type(value).__name__}"


def _describe_unsafe(value) -> str:
    import numpy as np
    if value is None:
        return "None"
    if isinstance(value, np.ndarray):
        return f"an ndarray of shape {value.shape}" + ("" if value.dtype.kind in "biuf" else f" of {value.dtype}")
    if isinstance(value, (int, float, complex, str, bool)):
        text = repr(value)
        return f"{type(value).__name__} {text[:40]}"
    return f"a {type(value).__name__}"


# --- what each member must return -------------------------------------------------------------

def plant_state(value):
    """A plant's own state: a 1-D array of real numbers (``reset``, ``step``)."""
    import numpy as np
    if value is None or isinstance(value, (str, bytes, dict)):
        raise TypeError("expected the plant's state, a 1-D array of numbers")
    try:
        arr = _real_array(value)
    except (TypeError, ValueError):
        raise TypeError("expected the plant's state, a 1-D array of numbers") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"expected the plant's state as a 1-D array of numbers, got shape {arr.shape}")
    return value


def start_state(value):
    """``reset``'s state: :func:`plant_state`, all finite."""
    import numpy as np
    plant_state(value)
    arr = np.asarray(value, dtype=float)
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"the start state is not finite at positions {bad[:8]}")
    return value


def measured(names: tuple):
    """A check of ``measure``'s return: a mapping holding every name of ``names`` as a real number
    (non-finite values are the loop's divergence), and ``actuation`` as 8 finite numbers if given."""
    import numbers
    from collections.abc import Mapping

    import numpy as np

    def check(value):
        if not isinstance(value, Mapping):
            raise TypeError(f"expected a dict of the measured states ({', '.join(names)})")
        missing = [n for n in names if n not in value]
        if missing:
            raise ValueError(f"no {', '.join(missing)} (it reported {', '.join(map(str, value)) or 'nothing'}); "
                             "the controller reads " + ", ".join(names))
        out = {}
        for k, v in value.items():
            if k == "actuation":
                try:
                    a = _real_array(v) if v is not None else None
                except (TypeError, ValueError):
                    a = np.full(0, np.nan)
                if a is not None and (a.shape != (8,) or not np.isfinite(a).all()):
                    raise ValueError(f"actuation must be 8 finite numbers (ACTUATORS order), got {_describe(v)}")
                out[k] = a
            elif isinstance(v, (numbers.Real, np.floating, np.integer)) and not isinstance(v, bool):
                out[k] = float(v)
            elif isinstance(v, np.ndarray) and v.shape == ():
                out[k] = float(v)
            elif k in names:
                raise TypeError(f"{k} is {_describe(v)}, not a number")
            else:
                out[k] = v
        return out
    return check


def report(value):
    """``report``'s return: a mapping (values read as numbers; missing ones are NaN)."""
    from collections.abc import Mapping
    if not isinstance(value, Mapping):
        raise TypeError("expected a dict of tire diagnostics (vehicle.plant_interface.REPORTED)")
    for k, v in value.items():
        try:
            float(v)
        except (TypeError, ValueError):
            raise TypeError(f"{k} is {_describe(v)}, not a number") from None
    return value


def control_step(params):
    """A check of a controller's ``step`` return: a :class:`comparison.controllers.ControlStep` (or an
    object with its fields) whose ``command`` is 8 finite numbers within the vehicle's actuator limits."""
    import numpy as np

    from vehicle.geometry import ACTUATORS
    from vehicle.problem import _actuator_limits

    from .step_result import ControlStep
    _, _, lo, hi = _actuator_limits(params)

    def check(value):
        if not hasattr(value, "command"):
            what = (f"a dict (keys {', '.join(map(str, list(value)[:6]))}); make it ControlStep(**it)"
                    if isinstance(value, dict) else _describe(value))
            raise TypeError(f"expected a ControlStep (comparison.controllers) with a command of 8 values, got {what}")
        try:
            cmd = _real_array(value.command)
        except (TypeError, ValueError):
            raise TypeError(f"its command is {_describe(value.command)}, not 8 numbers") from None
        if cmd.shape != (8,):
            raise ValueError(f"its command has shape {cmd.shape}; expected 8 values in ACTUATORS order "
                             f"({', '.join(ACTUATORS)})")
        if not np.isfinite(cmd).all():
            bad = [ACTUATORS[i] for i in np.flatnonzero(~np.isfinite(cmd))]
            raise ValueError(f"its command is not finite ({', '.join(bad)})")
        out_of = np.flatnonzero((cmd < lo) | (cmd > hi))
        if out_of.size:
            i = int(out_of[0])
            unit = "rad" if ACTUATORS[i].startswith("steer") else "N m"
            raise ValueError(f"its command {ACTUATORS[i]} = {cmd[i]:.6g} {unit} is beyond the vehicle's actuator "
                             f"limits [{lo[i]:.6g}, {hi[i]:.6g}] {unit}")
        if isinstance(value, ControlStep) and type(value.status) is str and isinstance(value.flags, tuple) \
                and all(_is_number(getattr(value, n)) for n in ("solve_time", "step_time", "cost", "defect")) \
                and all(_is_time(getattr(value, n)) for n in ("solve_time", "step_time")) \
                and _is_number(value.iterations):
            if value.command is not cmd:
                value.command = cmd
            return value
        # another object: its fields as a ControlStep, each checked
        fields = {"command": cmd}
        for name, kind in (("status", str), ("solve_time", float), ("step_time", float), ("iterations", int),
                           ("cost", float), ("message", str), ("phase", str), ("defect", float),
                           ("plan_grid", str)):
            if not hasattr(value, name):
                continue
            v = getattr(value, name)
            try:
                if kind is str:
                    fields[name] = v if isinstance(v, str) else _not_str(name, v)
                else:
                    fields[name] = kind(v) if _is_number(v) else _not_str(name, v)
            except (TypeError, ValueError):
                raise TypeError(f"its {name} is {_describe(v)}, not a {kind.__name__}") from None
            if name in ("solve_time", "step_time") and not _is_time(fields[name]):
                raise ValueError(f"its {name} is {fields[name]!r}: a time must be finite and >= 0 (or NaN)")
        flags = getattr(value, "flags", ())
        if isinstance(flags, str) or not all(isinstance(f, str) for f in flags):
            raise TypeError(f"its flags are {_describe(flags)}; expected a tuple of str")
        fields["flags"] = tuple(flags)
        for name in ("problem", "u_plan", "disturbance"):
            if hasattr(value, name):
                fields[name] = getattr(value, name)
        return ControlStep(**fields)
    return check


def _is_time(v) -> bool:
    """A duration [s]: finite and >= 0, or NaN (not measured)."""
    return math.isnan(v) or (math.isfinite(v) and v >= 0)


def _is_number(v) -> bool:
    import numbers
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _not_str(name, v):
    raise TypeError
