"""The package's structure: layers, import direction, module size and documented public names.

These tests read the source (``ast``), not the running objects, so they hold whatever is
imported at run time. docs/design.md ("Layout") explains the floors these tests keep.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "cmpc"

# Floors of the house, bottom first (docs/design.md, "Layout"). A module may import from its own
# floor or from a floor below, never from one above.
FLOORS = [
    {"checks", "files", "physics", "tire", "vehicle"},
    {"solvers"},
    {"config"},
    {"scenarios"},
    {"mpc"},
    {"sim"},
    {"report"},
    {"campaigns", "bench"},
    {"cli", "__init__"},
]

# Longest Python module, in lines.
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """Every cmpc module ``path`` imports, at module level or inside functions."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name in MODULES:
                found.add(name)
    return found


def _floor(module: str) -> int:
    parts = module.split(".")
    key = parts[1] if len(parts) > 1 else "__init__"
    for i, floor in enumerate(FLOORS):
        if key in floor:
            return i
    raise AssertionError(f"module {module} is on no floor of FLOORS: add its package there")


GRAPH = {m: _imports(p) - {m} for m, p in MODULES.items()}


def test_every_module_is_on_a_floor():
    for m in MODULES:
        if m != "cmpc":
            _floor(m)


def test_no_import_cycle():
    # Edges to a package's own __init__ from inside the package are how Python loads it; they
    # are not the package's own modules importing each other, so they do not count.
    def edges(m):
        return {t for t in GRAPH[m] if not m.startswith(t + ".")}

    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(edges(m)):
            if state.get(t) == 1:
                cycle = stack[stack.index(t):] + [t]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_imports_go_down_the_floors():
    up = []
    for m, targets in GRAPH.items():
        if m == "cmpc":
            continue
        for t in targets:
            if t != "cmpc" and _floor(t) > _floor(m):
                up.append(f"{m} (floor {_floor(m)}) imports {t} (floor {_floor(t)})")
    assert not up, "imports that run up the floors:\n" + "\n".join(sorted(up))


def test_the_core_never_imports_plotting_or_the_cli():
    core = [m for m in MODULES if _floor(m) <= _floor("cmpc.sim")]
    bad = []
    for m in core:
        tree = ast.parse(MODULES[m].read_text())
        for node in ast.walk(tree):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module]
            bad += [f"{m}: {x}" for x in mods if x.split(".")[0] == "matplotlib" or x == "cmpc.cli"]
    assert not bad


def test_reading_a_scenario_imports_no_solver():
    code = (
        "import sys, cmpc.scenarios\n"
        "sc = cmpc.scenarios.load('ice_turn')\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('piqp', 'clarabel', 'osqp', 'cvxpy')\n"
        "             or m.startswith(('cmpc.mpc', 'cmpc.sim', 'cmpc.solvers._treeqp'))\n"
        "             or m.endswith('_backend'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import cmpc.scenarios loaded: {out.stdout.strip()}"


@pytest.mark.parametrize("module", sorted(MODULES), ids=str)
def test_module_size(module):
    n = len(MODULES[module].read_text().splitlines())
    assert n <= MAX_LINES, f"{module} has {n} lines (at most {MAX_LINES})"


def _public_definitions(path: Path):
    """(qualified name, node) of the public functions, classes and methods of a module."""
    tree = ast.parse(path.read_text())
    declared = None
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            declared = {elt.value for elt in node.value.elts if isinstance(elt, ast.Constant)}
    for node in tree.body:
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            continue
        if node.name.startswith("_") or (declared is not None and node.name not in declared):
            continue
        yield node.name, node
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)) and not item.name.startswith("_"):
                    yield f"{node.name}.{item.name}", item


def _needs_parameters_section(node) -> bool:
    if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
        return False
    decorators = {getattr(d, "id", getattr(d, "attr", "")) for d in node.decorator_list}
    if "property" in decorators or "setter" in decorators:
        return False
    args = [a.arg for a in node.args.args + node.args.kwonlyargs if a.arg not in ("self", "cls")]
    return len(args) >= 2


def test_every_public_name_has_a_docstring():
    missing = []
    for m, path in MODULES.items():
        if ast.get_docstring(ast.parse(path.read_text())) is None:
            missing.append(f"{m} (module)")
        for name, node in _public_definitions(path):
            if ast.get_docstring(node) is None:
                missing.append(f"{m}.{name}")
    assert not missing, f"{len(missing)} public names without a docstring:\n" + "\n".join(missing)


def test_functions_with_parameters_document_them():
    # Numpydoc: a public function of two or more parameters names them under "Parameters" (a
    # dataclass or a one-argument function may say it in its summary).
    missing = []
    for m, path in MODULES.items():
        for name, node in _public_definitions(path):
            doc = ast.get_docstring(node) or ""
            if _needs_parameters_section(node) and "Parameters\n" not in doc:
                missing.append(f"{m}.{name}")
    assert not missing, f"{len(missing)} functions without a Parameters section:\n" + "\n".join(missing)


def test_sources_cite_only_the_paper_or_the_repository():
    # The design document the code cites is docs/design.md; "SPEC.toml" is a CLI placeholder.
    cite = re.compile(r"\bSPEC\b(?!\.toml)")
    cites = []
    for path in sorted(PACKAGE.rglob("*")):
        if path.suffix not in (".py", ".c", ".toml"):
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if cite.search(line):
                cites.append(f"{path.relative_to(PACKAGE.parent)}:{i}")
    assert not cites, "citations of a document outside the repository:\n" + "\n".join(cites)
