"""The command line's values, typed and range-checked once (each error one line naming the option).

``--set`` takes MPC settings checked by the scenario schema's ``[controller]`` types
(:class:`vehicle.schemas.ControllerTable`), ``--ipopt`` the Ipopt options latstab passes on with
their types, ``--noise`` a plant state and a standard deviation, and every output path is checked
writable before anything is computed.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from vehicle.schemas import MAX_STEPS, suggest


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: ``latstab run: error: argument --steps: ...``; no option is
    taken from an abbreviation (``--out`` is not ``--out-dir``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def integer(lo: int, hi: int, what: str = ""):
    """An argparse type: an integer in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer{what}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}{what}, got {value}")
        return value
    return parse


steps = integer(1, MAX_STEPS, " (closed-loop steps)")


def positive(text: str) -> float:
    """An argparse type: a positive finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def bounded(lo: float, hi: float):
    """An argparse type: a finite number in [lo, hi]."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f"must be a finite number in [{lo:g}, {hi:g}], got {text}")
        return value
    return parse


def noise(text: str) -> tuple[str, float]:
    """``STATE=SD``: a plant state name and a standard deviation >= 0 in its unit."""
    name, sep, val = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"takes STATE=SD (e.g. v_y=0.05), got {text!r}")
    try:
        sd = float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: standard deviation must be a number, got {val!r}") from None
    if not (math.isfinite(sd) and sd >= 0):
        raise argparse.ArgumentTypeError(f"{name}: standard deviation must be finite and >= 0, got {val}")
    return name, sd


def check_noise(items, states) -> dict:
    """--noise values as {state: sd}, the states checked against the plant's."""
    out = {}
    for name, sd in items or []:
        if name not in states:
            raise ValueError(f"--noise {name}: not a plant state{suggest(name, states)}; states: {list(states)}")
        if name in out:
            raise ValueError(f"--noise {name}: given twice")
        out[name] = sd
    return out


def setting(text: str) -> tuple[str, object]:
    """``SETTING=VALUE``: an MPC setting typed by the scenario schema (N=20, R=120, Q=1,2,3, P=dare)."""
    from pydantic import ValidationError

    from vehicle.schemas import ControllerTable, first_error
    key, sep, val = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"takes SETTING=VALUE (e.g. R=120), got {text!r}")
    fields = ControllerTable.model_fields
    if key not in fields:
        raise argparse.ArgumentTypeError(f"{key}: not an MPC setting{suggest(key, fields)}; settings: {sorted(fields)}")
    value = _literal(val)
    ann = str(fields[key].annotation)
    if "list" in ann and not isinstance(value, list) and not (key == "P" and isinstance(value, str)):
        value = [value]
    try:
        ControllerTable.model_validate({key: value})
    except ValidationError as exc:
        field, reason = first_error(exc, ControllerTable)
        raise argparse.ArgumentTypeError(f"{field}: {reason}") from None
    return key, tuple(value) if isinstance(value, list) else value


def _literal(text: str):
    """A command-line value as the TOML file would give it: int, float, true/false, a list, a string."""
    if "," in text:
        return [_literal(t) for t in text.split(",")]
    if text in ("true", "false"):
        return text == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            continue
    return text


#: The Ipopt options latstab passes on, with their types and ranges (Ipopt 3.14's documentation).
IPOPT_OPTIONS = {
    "tol": (float, 0.0, math.inf), "acceptable_tol": (float, 0.0, math.inf),
    "constr_viol_tol": (float, 0.0, math.inf), "dual_inf_tol": (float, 0.0, math.inf),
    "compl_inf_tol": (float, 0.0, math.inf), "max_cpu_time": (float, 0.0, math.inf),
    "max_wall_time": (float, 0.0, math.inf), "bound_relax_factor": (float, -1e-300, math.inf),
    "mu_init": (float, 0.0, math.inf), "bound_push": (float, 0.0, math.inf),
    "max_iter": (int, 0, 10**8), "acceptable_iter": (int, 0, 10**8), "print_level": (int, 0, 12),
    "mumps_mem_percent": (int, 0, 10**6), "mumps_pivtol": (float, -1e-300, 1.0),
    "mu_strategy": (str, ("monotone", "adaptive")), "hessian_approximation": (str, ("exact", "limited-memory")),
    "linear_solver": (str, ("mumps",)), "nlp_scaling_method": (str, ("none", "gradient-based", "equilibration-based")),
    "warm_start_init_point": (str, ("yes", "no")), "print_timing_statistics": (str, ("yes", "no")),
}


def ipopt_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE``: an Ipopt option of :data:`IPOPT_OPTIONS`, typed."""
    key, sep, val = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"takes KEY=VALUE (e.g. tol=1e-10), got {text!r}")
    if key not in IPOPT_OPTIONS:
        raise argparse.ArgumentTypeError(f"{key}: not an Ipopt option latstab passes on{suggest(key, IPOPT_OPTIONS)}; "
                                         f"known: {sorted(IPOPT_OPTIONS)}")
    kind, *limits = IPOPT_OPTIONS[key]
    if kind is str:
        if val not in limits[0]:
            raise argparse.ArgumentTypeError(f"{key}: must be one of {limits[0]}, got {val!r}")
        return key, val
    try:
        value = kind(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: must be {'an integer' if kind is int else 'a number'}, "
                                         f"got {val!r}") from None
    lo, hi = limits
    ok = (math.isfinite(value) and lo < value <= hi) if kind is float else (lo <= value <= hi)
    if not ok:
        raise argparse.ArgumentTypeError(f"{key}: out of range, got {val}")
    return key, value


def output_dir(path, option: str) -> Path:
    """A folder the command may write into, created now; refused before any work when it cannot be."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {p}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{option} {p}: cannot create the folder ({exc.strerror})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {p}: the folder is not writable")
    return p


def output_file(path, option: str) -> Path:
    """A file the command may write (its folder created now); refused before any work when it cannot be."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {p}: is a folder; give a file name")
    output_dir(p.parent if str(p.parent) else ".", option)
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{option} {p}: the file is not writable")
    return p


def interrupted(what: str = "") -> int:
    """Ctrl-C: one line, exit status 130."""
    print(f"\nlatstab: interrupted{(': ' + what) if what else ''}", file=sys.stderr)
    return 130
