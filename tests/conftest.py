import faulthandler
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


#: the longest a test may take [s] before the run is ended with every thread's stack on stderr
#: (LATSTAB_TEST_TIMEOUT; slow tests get ten times it).  A hang (a sweep waiting on a lost task, a
#: subprocess that never ends) then fails CI in minutes, with the place it hung, instead of at CI's limit.
TEST_TIMEOUT = float(os.environ.get("LATSTAB_TEST_TIMEOUT", "300"))


@pytest.fixture(autouse=True)
def _no_test_hangs(request):
    """A watchdog thread, not a signal (the boundary's timer, SIGALRM, stays the code's): past the limit
    it lifts pytest's capture, prints the test's name and every thread's stack, and ends the run."""
    import threading
    limit = TEST_TIMEOUT * (10 if request.node.get_closest_marker("slow") else 1)

    def hung():
        capman = request.config.pluginmanager.getplugin("capturemanager")
        if capman is not None:
            capman.suspend_global_capture(in_=True)
        print(f"\n{request.node.nodeid} ran past {limit:g} s (LATSTAB_TEST_TIMEOUT): ending the test run; "
              "its threads:", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(3)

    timer = threading.Timer(limit, hung)
    timer.daemon = True
    timer.start()
    yield
    timer.cancel()


@pytest.fixture(scope="session")
def ev():
    return V.load_vehicle("general_ev")


@pytest.fixture(scope="session")
def dallara():
    return V.load_vehicle("dallara_av21")
