"""The plant kind latstab-python: latstab's plant on Python floats, from the CLI, a scenario or a sweep."""
import pytest

from comparison.plants import make_plant
from vehicle.scenarios import ScenarioFileError, load_scenario, parse_plant


def test_latstab_python_is_the_python_engine():
    sc = load_scenario("dallara_overtake_nominal")
    assert make_plant(sc, "latstab-python").engine == "python"
    assert make_plant(sc, "latstab").engine in ("c", "vm")
    assert parse_plant("latstab-python", "--plant", "--plant") == {"kind": "latstab", "engine": "python"}


def test_latstab_python_refuses_a_second_engine():
    with pytest.raises(ScenarioFileError, match="already sets the engine"):
        parse_plant({"kind": "latstab-python", "engine": "compiled"}, "f.toml")
    with pytest.raises(ScenarioFileError, match="plant.engine"):
        parse_plant({"kind": "latstab", "engine": "jax"}, "f.toml")
