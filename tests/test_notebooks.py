"""The notebooks run top to bottom (their assertions are the checks)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("[0-9][0-9]_*.py"))


def test_the_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    assert names[:4] == ["01_one_sided_convexity.py", "02_global_optimality.py", "03_scp_free_maneuver.py",
                         "04_library.py"]


#: Notebooks that take over ~5 s on 2 cores (notebooks/README.md: ~15 s, ~12 s, ~15 s).
SLOW = {"02_global_optimality", "03_scp_free_maneuver", "04_library"}


@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.slow) if p.stem in SLOW else p
                                  for p in NOTEBOOKS], ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", CVXAVOID_FIGURES=str(tmp_path))
    proc = subprocess.run(
        [sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, f"{path.name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert list(tmp_path.glob("*.png")), "the notebook saved no figure"
    assert f"figures in {tmp_path}" in proc.stdout, "the notebook does not say where its figures went"
