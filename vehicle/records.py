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
