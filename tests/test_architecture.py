"""Layering rules of the package, checked on the source (ast), not by convention.

- the folders are layers, in the order of :data:`LAYERS` (written here once): a module imports
  only from its own layer or from layers below it, never upward;
- no import cycle between modules anywhere in ``cvxavoid`` (lazy imports inside functions count);
- the independent reference (``cvxavoid.evidence.reference``) imports nothing of the planner;
- nothing imports the CLI (``cvxavoid.cli``) but the console entry point;
- plotting stays out of the numerics: only the CLI imports ``cvxavoid.plotting``;
- matplotlib is imported lazily (inside functions), so ``import cvxavoid`` does not load it.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "cvxavoid"

#: Lowest first. Each entry is a module or a folder of ``cvxavoid``; a module may import from its
#: own entry and from the entries before it. ``cvxavoid`` (the package ``__init__``) is the top.
LAYERS = [
    # foundation: no cvxavoid imports
    ["_version", "_lazy", "_numba", "exceptions", "status", "files", "jsonable"],
    ["executors"],  # processes or Dask, for the library build and fleet planning
    ["traffic"],  # DAIDALUS traffic files: below scenario, whose traffic key reads them
    ["scenario"],
    ["encounter"],
    ["transcription"],
    ["verification"],
    ["result"],
    ["convex"],
    ["free"],
    ["api"],
    ["flight"],
    ["evidence"],
    ["library"],
    ["fleet"],  # fleets: prioritized planning on top of the planners and the library
    ["plotting"],
    ["bench", "baselines"],
    ["cli"],
    [""],  # the package __init__
]

#: What the independent reference may use: it must not share a line of code with the planner.
REFERENCE_ALLOWED = {"cvxavoid.exceptions", "cvxavoid.scenario"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(path: Path, top_level_only: bool = False) -> set[str]:
    """Every module ``path`` imports (``from pkg import mod`` resolved to ``pkg.mod``)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in MODULES)
    return out


def _internal(path: Path) -> set[str]:
    return {m for m in _imports(path) if m in MODULES}


def _layer(module: str) -> int:
    rest = module.removeprefix("cvxavoid").removeprefix(".")
    head = rest.split(".")[0]
    for i, names in enumerate(LAYERS):
        if head in names:
            return i
    raise AssertionError(f"{module}: not in any layer of LAYERS; add its folder to the list")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_upward_import(module):
    here = _layer(module)
    for dep in _internal(MODULES[module]):
        # a package __init__ is its folder's docstring: importing it is importing its layer
        assert _layer(dep) <= here, (
            f"{module} (layer {LAYERS[here]}) imports {dep} (layer {LAYERS[_layer(dep)]}), a higher layer"
        )


def test_foundation_imports_nothing_of_cvxavoid():
    for name in LAYERS[0]:
        assert not _internal(MODULES[f"cvxavoid.{name}"]), name


def test_every_module_has_a_docstring():
    missing = [m for m, p in MODULES.items() if not ast.get_docstring(ast.parse(p.read_text()))]
    assert not missing, missing


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    graph = {m: _internal(p) - {m} for m, p in MODULES.items()}
    assert _cycles(graph) == []


def test_cycle_detector_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_reference_is_independent_of_the_planner():
    deps = _internal(MODULES["cvxavoid.evidence.reference"])
    assert deps <= REFERENCE_ALLOWED, deps - REFERENCE_ALLOWED


@pytest.mark.parametrize("module", sorted(MODULES))
def test_cli_and_plotting_stay_on_top(module):
    path = MODULES[module]
    imports = _imports(path)
    if module not in ("cvxavoid.cli",):
        assert "cvxavoid.cli" not in imports, f"{module} imports the CLI"
        assert "cvxavoid.plotting" not in imports, f"{module} imports plotting"
    top = _imports(path, top_level_only=True)
    assert not any(m == "matplotlib" or m.startswith("matplotlib.") for m in top), \
        f"{module} imports matplotlib at module level"


def test_import_cvxavoid_does_not_load_matplotlib():
    code = "import sys, cvxavoid, cvxavoid.flight.simulation; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_public_api_names_resolve():
    import cvxavoid

    assert set(cvxavoid.__all__) - {"__version__"} == set(cvxavoid._EXPORTS)
    for name in cvxavoid.__all__:
        assert getattr(cvxavoid, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        cvxavoid.nope  # noqa: B018
