"""Building frozen dataclass records without their generated ``__init__``.

A frozen dataclass's ``__init__`` sets every field through ``object.__setattr__``.
The realtime controller builds five such records per control step (the problem, the
operating point, the tire linearization, the linear and the discrete model) with 7-28
fields each; one dictionary update per record does the same work at a fraction of the cost.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache


@lru_cache(maxsize=None)
def _fields(cls) -> frozenset:
    if not dataclasses.is_dataclass(cls) or hasattr(cls, "__post_init__") or hasattr(cls, "__slots__"):
        raise TypeError(f"{cls.__name__} is not a plain dataclass without __post_init__ or slots")
    return frozenset(f.name for f in dataclasses.fields(cls))


def build_frozen(cls, **values):
    """An instance of the dataclass ``cls`` holding ``values``, which must name every field.

    Equal (``==``) to ``cls(**values)``; no field default or ``__post_init__`` is involved.
    """
    names = _fields(cls)
    if values.keys() != names:
        missing, extra = sorted(names - values.keys()), sorted(values.keys() - names)
        raise TypeError(f"{cls.__name__}: missing fields {missing}, unknown fields {extra}")
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


def cached_hash(cls):
    """A frozen dataclass whose hash is computed once per instance (the dataclass's own hash of its
    fields, so equal records still hash equal).

    Vehicle parameters and MPC settings key the caches a control step consults (a dozen lookups a
    step); hashing their 30-70 fields costs about a microsecond each time.  The kept hash is left out
    of pickles: a string's hash differs between processes.
    """
    generated = cls.__hash__
    if generated is None:
        raise TypeError(f"{cls.__name__} is not hashable")

    def __hash__(self):
        h = self.__dict__.get("_hash_")
        if h is None:
            h = generated(self)
            self.__dict__["_hash_"] = h
        return h

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_hash_", None)
        return state

    cls.__hash__, cls.__getstate__ = __hash__, __getstate__
    return cls
