"""The package boundaries STYLE.md fixes, checked on the source."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imports(package: str, skip: tuple = ()) -> set[str]:
    names = set()
    for path in (ROOT / package).rglob("*.py"):
        if path.relative_to(ROOT).as_posix() in skip:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package, forbidden", [
    ("vehicle", {"pyomo", "casadi", "osqp", "cyipopt", "realtime", "reference", "comparison"}),
    ("realtime", {"reference", "comparison", "pyomo"}),
    ("reference", {"realtime", "comparison", "osqp"}),
])
def test_package_boundaries(package, forbidden):
    found = _imports(package, skip=("vehicle/ops.py",)) & forbidden
    assert not found, found
    if package == "vehicle":      # the seam may import CasADi and nothing else of the list
        assert not (_imports("vehicle") & (forbidden - {"casadi"}))


def test_casadi_only_through_the_ops_seam():
    """vehicle may use CasADi as the one model's expression engine, in vehicle/ops.py alone (and
    there only in functions, so importing vehicle does not import CasADi)."""
    assert "casadi" not in _imports("vehicle", skip=("vehicle/ops.py",))
    ops_src = (ROOT / "vehicle" / "ops.py").read_text()
    top = [n for n in ast.parse(ops_src).body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not any("casadi" in ast.dump(n) for n in top)
    assert "nlpsol" not in ops_src and "qpsol" not in ops_src      # an expression engine, never an optimizer
