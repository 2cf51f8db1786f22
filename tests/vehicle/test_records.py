"""build_frozen gives the record the generated __init__ gives, and refuses what it cannot build."""
import numpy as np
import pytest

from vehicle.models import LinearModel, ModelStructure
from vehicle.records import build_frozen
from vehicle.tires import TireLinearization


def test_build_frozen_equals_the_generated_init():
    vals = {f: np.arange(4.0) + i for i, f in enumerate(("alpha", "sigma", "F_z", "F_x", "F_y", "c_alpha", "c_sigma"))}
    a, b = build_frozen(TireLinearization, **vals), TireLinearization(**vals)
    assert type(a) is TireLinearization and repr(a) == repr(b)
    assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in vals)
    with pytest.raises(AttributeError):          # still frozen
        a.alpha = None


def test_build_frozen_refuses_missing_or_unknown_fields_and_post_init_classes():
    with pytest.raises(TypeError, match="missing fields"):
        build_frozen(TireLinearization, alpha=1.0)
    with pytest.raises(TypeError, match="unknown fields"):
        build_frozen(LinearModel, **{f: None for f in LinearModel.__dataclass_fields__}, extra=1)
    with pytest.raises(TypeError, match="__post_init__"):
        build_frozen(ModelStructure)
