"""Layering rules of the package, checked on the source (ast), not by convention.

- nothing imports the CLI (``cvxavoid.cli``) but the console entry point;
- plotting stays out of the numerics: only the CLI imports ``cvxavoid.plotting``;
- matplotlib is imported lazily (inside functions), so ``import cvxavoid`` does not load it.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "cvxavoid"
MODULES = sorted(p for p in PKG.glob("*.py"))


def _imports(path: Path, top_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_layering(path):
    imports = _imports(path)
    if path.name != "cli.py":
        assert "cvxavoid.cli" not in imports, f"{path.name} imports the CLI"
        assert "cvxavoid.plotting" not in imports, f"{path.name} imports plotting"
    top = _imports(path, top_level_only=True)
    assert not any(m == "matplotlib" or m.startswith("matplotlib.") for m in top), \
        f"{path.name} imports matplotlib at module level"


def test_import_cvxavoid_does_not_load_matplotlib():
    code = "import sys, cvxavoid, cvxavoid.simulation; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
