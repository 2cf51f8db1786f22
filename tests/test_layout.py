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


@pytest.mark.parametrize("package", ["vehicle", "realtime", "reference", "comparison"])
def test_no_import_circle_within_a_package(package):
    """Modules of a package import each other without a circle, lazy (in-function) imports included."""
    edges = {}
    for path in (ROOT / package).rglob("*.py"):
        mod = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        deps = set()
        base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                parent = base[:len(base) - node.level + 1]
                target = ".".join(parent + ([node.module] if node.module else []))
                names = [target] if node.module else [f"{target}.{a.name}" for a in node.names]
                deps |= set(names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(package + "."):
                deps.add(node.module)
        edges[mod] = {d for d in deps if d != mod}
    known = set(edges)
    graph = {m: {d for d in ds if d in known and d != package} for m, ds in edges.items() if m != package}
    state = {}

    def visit(m, trail):
        if state.get(m) == 1:
            raise AssertionError(f"import circle: {' -> '.join(trail + [m])}")
        if state.get(m) == 2:
            return
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            visit(d, trail + [m])
        state[m] = 2
    for m in sorted(graph):
        visit(m, [])
