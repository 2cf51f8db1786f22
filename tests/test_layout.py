"""The package boundaries STYLE.md fixes, checked on the source."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imports(package: str) -> set[str]:
    names = set()
    for path in (ROOT / package).rglob("*.py"):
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
    assert not (_imports(package) & forbidden), _imports(package) & forbidden
