"""The documentation runs (issue 11, item 2).

- Every fenced code block of README.md: ``python`` blocks are executed in order in one
  namespace (in a temporary directory); ``yaml`` / ``json`` blocks are scenario files and must
  load; ``bash`` blocks run their ``cvxavoid ...`` lines (the CLI, in-process) after the YAML
  scenario was saved under the name the README gives it. The install blocks (``pip install``)
  are the README's two commands: a fresh virtual environment is not built here, so they are
  only checked to install this package and to run what the other tests run.
- notebooks/README.md's commands: the cheap one (``jupytext --to notebook``) runs on a copy; the
  notebook runs themselves are tests/test_notebooks.py's (checked: same notebooks, same
  ``CVXAVOID_FIGURES`` variable).
- Docstring examples (``>>>``) of the package: doctest.
"""

from __future__ import annotations

import ast
import contextlib
import doctest
import importlib
import io
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_notebooks import NOTEBOOKS

from cvxavoid import cli
from cvxavoid.exceptions import ScenarioError
from cvxavoid.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
NOTEBOOKS_README = ROOT / "notebooks" / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```\s*$", re.S | re.M)
#: Written on the line before a block that is too expensive to run here: names the test that does.
MARK = r"<!-- readme-test: not run here \(([^)]*)\); (tests/test_\w+\.py) runs it -->"
NOT_RUN = re.compile(MARK + r"\n$")


def blocks(path: Path, lang: str, *, skipped: bool = False) -> list[str]:
    """The fenced code blocks of ``path`` in language ``lang``, in order: those to run, or
    (``skipped``) those marked as not run here."""
    text = path.read_text(encoding="utf-8")
    out = []
    for m in FENCE.finditer(text):
        if m.group(1) == lang and bool(NOT_RUN.search(text[:m.start()])) == skipped:
            out.append(m.group(2))
    return out


def commands(block: str) -> list[str]:
    """The command lines of a bash block (comments stripped, continuation lines joined)."""
    text = re.sub(r"\\\n\s*", " ", block)
    return [c for c in (line.split(" #")[0].strip() for line in text.splitlines())
            if c and not c.startswith("#")]


def test_readme_has_the_blocks_a_user_needs():
    langs = [kind for kind, _ in FENCE.findall(README.read_text(encoding="utf-8"))]
    assert langs.count("python") >= 1 and "yaml" in langs and langs.count("bash") >= 3
    assert "docs/demo.png" in README.read_text(encoding="utf-8") and (ROOT / "docs" / "demo.png").is_file()


def _promised(call: str) -> str:
    """The value README's comment promises for the line ``call`` (the comment up to a comma)."""
    lines = README.read_text(encoding="utf-8").splitlines()
    line = next(ln for ln in lines if ln.lstrip().startswith(call))
    return line.split("# ", 1)[1].split(", over")[0].strip()


def test_python_blocks_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for i, code in enumerate(blocks(README, "python")):
        exec(compile(code, f"README.md python block {i}", "exec"), namespace)  # noqa: S102
    out = capsys.readouterr().out
    # the API block: its printed values are those its comments promise
    res = namespace["res"]
    assert out.startswith(res.summary())
    printed = f"{res.status} {round(res.cost, 2)} {res.side}"
    assert printed in out and printed == _promised("print(res.status, round(res.cost, 2), res.side)")
    printed = f"{res.min_separation:.4f} m"
    assert printed in out and printed == _promised('print(f"{res.min_separation:.4f} m")')
    assert (tmp_path / "sim1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res2, res3 = namespace["res2"], namespace["res3"]
    assert res2.ok and res3.ok and res3.certificate["certified"]
    assert res3.cost == pytest.approx(res2.cost, rel=1e-6)  # fast path: the same optimum


def test_quoted_errors_are_the_real_ones():
    # prose such as: `sc.replace(safety_distance=-1)` raises `ScenarioError: FIELD: REASON`
    text = " ".join(README.read_text(encoding="utf-8").split())
    claims = re.findall(r"`(sc\.[^`]+)` raises `ScenarioError: ([^`]+)`", text)
    assert claims
    sc = load_scenario("simulation1")
    for expr, message in claims:
        with pytest.raises(ScenarioError) as info:
            eval(expr, {"sc": sc})  # noqa: S307
        assert str(info.value) == message


def test_blocks_not_run_here_are_covered_and_import():
    text = README.read_text(encoding="utf-8")
    marks = re.findall(MARK, text)
    skipped = blocks(README, "python", skipped=True)
    assert len(marks) == len(skipped)  # every mark sits on the line before a python block
    for reason, test_file in marks:
        assert (ROOT / test_file).is_file() and reason.strip(), test_file
    for code in skipped:
        # the names it imports exist; the rest is the named test's work
        imports = [node for node in ast.parse(code).body if isinstance(node, (ast.Import, ast.ImportFrom))]
        assert imports
        exec(compile(ast.Module(body=imports, type_ignores=[]), "README.md", "exec"), {})  # noqa: S102


def _scenario_blocks() -> list[tuple[str, str]]:
    return [("yaml", b) for b in blocks(README, "yaml")] + [("json", b) for b in blocks(README, "json")]


@pytest.mark.parametrize(("lang", "text"), _scenario_blocks())
def test_scenario_blocks_load(tmp_path, lang, text):
    path = tmp_path / f"block.{lang}"
    path.write_text(text, encoding="utf-8")
    sc = load_scenario(path)
    assert isinstance(sc, Scenario) and sc.intruders


def _saved_scenarios(tmp_path: Path) -> None:
    """Save each README scenario block under the file name the README gives it."""
    text = README.read_text(encoding="utf-8")
    for kind, body in FENCE.findall(text):
        if kind in ("yaml", "json"):
            start = text.index(body)
            name = re.findall(r"save it as `([\w.-]+)`", text[:start])
            assert name, "a scenario block needs a name ('save it as `NAME`') before it"
            (tmp_path / name[-1]).write_text(body, encoding="utf-8")


def test_bash_blocks(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _saved_scenarios(tmp_path)
    ran = 0
    for block in blocks(README, "bash"):
        for line in commands(block):
            if "pip install" in line:
                # the two commands: install this package (plain or with the test extra), then
                # run the demo or the test suite
                assert re.search(r'pip install (\.|-e "\.\[test\]")( |$)', line), line
                assert line.endswith(("cvxavoid demo", "python -m pytest -n 2")), line
                continue
            argv = shlex.split(line)
            assert argv[0] == "cvxavoid", f"README command not covered by this test: {line}"
            code = cli.main(argv[1:])
            out, err = capsys.readouterr()
            assert code == cli.EXIT_OK, f"{line}: exit {code}\n{err}"
            assert out.strip()
            ran += 1
    assert ran >= 1


def test_notebooks_readme_commands(tmp_path):
    lines = [c for b in blocks(NOTEBOOKS_README, "bash") for c in commands(b)]
    assert lines
    tested = {p.relative_to(ROOT).as_posix() for p in NOTEBOOKS}
    for line in lines:
        argv = shlex.split(line)
        env = [a for a in argv if re.fullmatch(r"[A-Z_]+=\S*", a)]
        argv = argv[len(env):]
        if argv[0] == "python":
            # running a notebook: tests/test_notebooks.py runs every one, with this variable
            assert argv[1] in tested and all(e.split("=")[0] == "CVXAVOID_FIGURES" for e in env)
            continue
        assert argv[:3] == ["jupytext", "--to", "notebook"], line
        source = ROOT / argv[3]
        copy = tmp_path / argv[3]
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(source, copy)
        proc = subprocess.run([sys.executable, "-m", "jupytext", *argv[1:]], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        notebook = json.loads(copy.with_suffix(".ipynb").read_text(encoding="utf-8"))
        code = [c for c in notebook["cells"] if c["cell_type"] == "code"]
        assert code and not any(c.get("outputs") for c in code)  # "no outputs stored"


#: Modules whose docstrings hold ``>>>`` examples (found by scanning the package).
DOCTEST_MODULES = sorted(
    ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
    for p in (ROOT / "cvxavoid").rglob("*.py") if ">>> " in p.read_text(encoding="utf-8"))


def test_there_are_docstring_examples():
    assert {"cvxavoid", "cvxavoid.scenario"} <= set(DOCTEST_MODULES)


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    with contextlib.redirect_stdout(io.StringIO()) as report:
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0
    assert result.failed == 0, report.getvalue()
