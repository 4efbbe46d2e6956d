"""What the default install gives (issue 11, item 1).

numba and CasADi are dependencies of ``pip install .``, because the README's speeds need them.
Where one is missing anyway (a platform without wheels), the code falls back to a slower path
and says so once, with how to get the package: checked here in a fresh interpreter with the
package hidden.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import run_cli

ROOT = Path(__file__).resolve().parents[1]


def _requirement_names(specs: list[str]) -> set[str]:
    return {s.split(">")[0].split("=")[0].split("<")[0].split("[")[0].strip().lower() for s in specs}


def test_default_install_has_the_accelerators_and_extras_say_what_they_add():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert {"numba", "casadi", "h5py", "tqdm"} <= _requirement_names(project["dependencies"])
    extras = project["optional-dependencies"]
    assert "distributed" in _requirement_names(extras["cluster"])
    assert "jupytext" in _requirement_names(extras["notebooks"])
    assert "jupytext" in _requirement_names(extras["test"])  # tests/test_readme.py runs it


#: In a fresh interpreter with ``HIDDEN`` not importable: run ``CODE``, report the warnings.
_HIDDEN = """
import json, sys, warnings
sys.modules[{hidden!r}] = None  # import raises ImportError
warnings.simplefilter("default")
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
{code}
found = [(w.category.__name__, str(w.message)) for w in caught
         if w.category.__name__ == "FallbackWarning"]
print(json.dumps(found))
"""

_FAST_PATH = """
    from cvxavoid import Planner, load_scenario
    sc = load_scenario("simulation1")
    planner = Planner(sc, fast=True)
    a, b = planner.solve(), planner.solve()
    assert a.ok and b.ok and abs(a.cost - b.cost) <= 1e-9 * a.cost
"""

_NLP = """
    from cvxavoid.evidence.nlp import auto_method
    assert [auto_method(), auto_method()] == ["slsqp", "slsqp"]
"""


@pytest.mark.parametrize(("hidden", "code", "name"), [
    ("numba", _FAST_PATH, "numba"),
    ("casadi", _NLP, "CasADi"),
], ids=["numba", "casadi"])
def test_a_missing_accelerator_is_announced_once(hidden, code, name):
    script = _HIDDEN.format(hidden=hidden, code=code)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    found = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(found) == 1, found  # two solves (two NLP method choices), one warning
    assert found[0][1].startswith(f"{name} is not installed") and f"(pip install {hidden})" in found[0][1]


def test_cli_prints_the_fallback_as_one_note_line(capsys, monkeypatch):
    import warnings

    import cvxavoid.api
    from cvxavoid.exceptions import FallbackWarning

    real = cvxavoid.api.plan

    def plan(scenario, **kw):  # as the fast path or the NLP would, deep inside a command
        warnings.warn("numba is not installed: slower (pip install numba)", FallbackWarning,
                      stacklevel=2)
        return real(scenario, **kw)

    monkeypatch.setattr(cvxavoid.api, "plan", plan)
    code, out, err = run_cli(capsys, "solve", "no_conflict")
    assert code == 0 and out.startswith("no_conflict: optimal")
    assert err.splitlines() == ["cvxavoid: note: numba is not installed: slower (pip install numba)"]
