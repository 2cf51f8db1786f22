import os
import sys

import pytest

import vehicle as V

#: module-level memo dicts of the packages (each keyed by what it depends on)
_MEMO_DICTS = ("_ADAPTERS", "_WHEELS_CACHE", "_COMPILED", "_STATIC_LAST", "_LAST", "_PACKED", "_ADDRESSES")
#: module-level memo values, None until first built, by module (a constant of the same name elsewhere,
#: such as reference.ipopt_bridge's status table, is not a memo)
_MEMO_VALUES = {"realtime.osqp_solver": ("_STATUS",)}
_PACKAGES = ("vehicle", "realtime", "reference", "comparison")


def _clear_memos() -> None:
    """Empty every ``lru_cache`` and memo dict of the four packages.

    Under mutation testing (TESTING.md) one process runs many mutants in turn: a value
    memoized under one mutant (or the clean code) would otherwise answer for the next, and
    a compiled plant traced from the clean model would hide a mutant in it.
    """
    for name, mod in list(sys.modules.items()):
        if mod is None or name.split(".")[0] not in _PACKAGES:
            continue
        for attr, value in list(vars(mod).items()):
            if hasattr(value, "cache_clear") and getattr(value, "__module__", None) == name:
                value.cache_clear()
            elif attr in _MEMO_DICTS and isinstance(value, dict):
                value.clear()
            elif attr in _MEMO_VALUES.get(name, ()):
                setattr(mod, attr, None)


@pytest.fixture(autouse=True)
def _fresh_memos_under_mutation():
    """Fresh memos for every test while mutmut runs one (``MUTANT_UNDER_TEST`` set), and the plant
    in CasADi's VM (tracing the mutated model; compiling every mutant would take seconds each)."""
    if os.environ.get("MUTANT_UNDER_TEST"):
        os.environ["LATSTAB_JIT"] = "0"
        _clear_memos()
    yield


@pytest.fixture(scope="session")
def ev():
    return V.load_vehicle("general_ev")


@pytest.fixture(scope="session")
def dallara():
    return V.load_vehicle("dallara_av21")
