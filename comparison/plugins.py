"""User code named as ``module:attr``: a plant or a controller latstab did not write.

``module`` is imported as Python imports it, with the current folder on the path (so a
file ``my_plant.py`` beside you is ``my_plant:MyPlant``); ``attr`` may be dotted.  Every
failure is one line naming the option, the spec and the reason.
"""
from __future__ import annotations

import importlib
import os
import sys


class PluginError(ValueError):
    """A ``module:attr`` spec cannot be loaded."""


def load_object(spec: str, what: str):
    """The object a ``module:attr`` spec names; ``what`` names the option in errors."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise PluginError(f"{what} {spec!r}: expected 'module:attr'")
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    try:
        obj = importlib.import_module(module_name)
    except ImportError as exc:
        raise PluginError(f"{what} {spec!r}: cannot import module {module_name!r} ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - the user's module failed while importing
        raise PluginError(f"{what} {spec!r}: importing {module_name!r} raised {type(exc).__name__}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PluginError(f"{what} {spec!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise PluginError(f"{what} {spec!r}: {attr!r} is not callable (a class or a factory function)")
    return obj
