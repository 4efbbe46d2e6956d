"""Tests of the command-line interface (cvxavoid.cli), run in-process through ``main``."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import pytest
from helpers import cached_plan
from helpers import run_cli as run
from helpers import strict_json as _strict_json

import cvxavoid
import cvxavoid.api
from cvxavoid import cli
from cvxavoid.exceptions import SolverError
from cvxavoid.scenario import bundled_scenarios, load_scenario

REQUIRED_KEYS = {"status", "cost", "side", "conflict", "min_separation", "min_separation_time",
                 "solve_time", "solver", "t", "position", "control"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

VALID = {
    "own": {"position": [0.0, 0.0, 0.0], "velocity": [5.0, 0.0, 0.0]},
    "intruders": [{"position": [150.0, -150.0, 0.0], "velocity": [0.0, 5.0, 0.0]}],
    "safety_distance": 20.0,
    "horizon": 60.0,
}

#: The status and exit code each bundled scenario must give, from what it was built to be
#: (``cvxavoid scenarios --verbose``), not from the output: blocked_end is infeasible by
#: construction (a hovering intruder on the end point); every other one is a solvable encounter
#: whose plan the independent verification accepts.
BUNDLED_OUTCOME = {
    "blocked_end": ("infeasible", cli.EXIT_INFEASIBLE),
    "near_head_on": ("optimal", cli.EXIT_OK),
    "no_conflict": ("optimal", cli.EXIT_OK),
    "oblique_left": ("optimal", cli.EXIT_OK),
    "oblique_right": ("optimal", cli.EXIT_OK),
    "simulation1": ("optimal", cli.EXIT_OK),
    "two_intruders": ("optimal", cli.EXIT_OK),
    "vertical_crossing": ("optimal", cli.EXIT_OK),
}


@pytest.fixture(autouse=True)
def _plan_once(monkeypatch):
    """The CLI's planner call, memoized for the session (``helpers.cached_plan``).

    These tests check the CLI's handling of a plan (parsing, overrides, JSON, files, exit
    codes); the plans themselves are checked in test_accuracy / test_planner. The CLI still
    builds the scenario and passes its overrides: the cache key is the resolved scenario and
    the solver, so a wrong scenario or override gives a different plan.
    """
    monkeypatch.setattr(cvxavoid.api, "plan", cached_plan)





def _write(tmp_path: Path, data: dict, name: str = "scenario.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------- solve
def test_solve_simulation1_json(capsys):
    code, out, err = run(capsys, "solve", "simulation1", "--json")
    assert code == cli.EXIT_OK
    assert err == ""
    d = _strict_json(out)
    assert REQUIRED_KEYS <= d.keys()
    assert d["status"] == "optimal"
    assert d["conflict"] is True
    assert d["side"] == ["right"] == d["passing_sides"]
    assert d["solver"] == "CLARABEL"
    r = load_scenario("simulation1").safety_distance
    assert d["min_separation"] >= r * (1 - 1e-4)
    assert 0.0 <= d["min_separation_time"] <= 60.0
    assert d["planned_min_separation"] < r  # the planned route is in conflict
    assert math.isfinite(d["cost"]) and d["cost"] > 0
    assert d["verification"]["ok"] is True
    n = len(d["t"])
    assert n > 100 and len(d["position"]) == n and len(d["control"]) == n
    assert all(len(p) == 3 for p in d["position"])
    assert d["t"][0] == 0.0 and d["t"][-1] == pytest.approx(60.0)


def test_solve_summary(capsys):
    code, out, err = run(capsys, "solve", "simulation1")
    assert code == 0 and err == ""
    assert out.startswith("simulation1: optimal")
    assert "right" in out and "verified: ok" in out


def test_solve_scenario_file(capsys, tmp_path):
    code, out, _ = run(capsys, "solve", str(_write(tmp_path, VALID, "crossing.json")), "--json")
    assert code == 0
    d = _strict_json(out)
    assert d["scenario"] == "crossing" and d["status"] == "optimal" and d["conflict"] is True


def test_blocked_end_is_infeasible(capsys):
    code, out, _ = run(capsys, "solve", "blocked_end", "--json")
    assert code == cli.EXIT_INFEASIBLE
    d = _strict_json(out)
    assert d["status"] == "infeasible"
    assert d["cost"] is None  # nan in the API, null in JSON
    assert d["conflict"] is True


def test_infeasible_summary_still_printed(capsys):
    code, out, _ = run(capsys, "solve", "blocked_end")
    assert code == 1
    assert out.startswith("blocked_end: infeasible")


def test_no_conflict(capsys):
    code, out, _ = run(capsys, "solve", "no_conflict", "--json")
    assert code == 0
    d = _strict_json(out)
    assert d["status"] == "optimal"
    assert d["conflict"] is False
    assert d["cost"] == 0
    assert d["side"] == [None]


def test_outcome_table_covers_the_bundled_scenarios():
    assert sorted(BUNDLED_OUTCOME) == bundled_scenarios()


@pytest.mark.parametrize("name", bundled_scenarios())
def test_every_bundled_scenario_gives_strict_json(capsys, name):
    status, expected = BUNDLED_OUTCOME[name]
    code, out, _ = run(capsys, "solve", name, "--json")
    d = _strict_json(out)
    assert (d["status"], code) == (status, expected)
    if status == "optimal":
        assert d["verification"]["ok"] is True
    assert len(d["side"]) == len(load_scenario(name).intruders)


def test_osqp(capsys):
    code, out, _ = run(capsys, "solve", "simulation1", "--solver", "osqp", "--json")
    assert code == 0
    d = _strict_json(out)
    assert d["solver"] == "OSQP" and d["status"] == "optimal" and d["side"] == ["right"]


def test_overrides(capsys):
    code, out, _ = run(capsys, "solve", "simulation1", "--side", "left", "--json")
    assert code == 0
    assert _strict_json(out)["side"] == ["left"]
    code, out, _ = run(capsys, "solve", "simulation1", "--maneuver", "vertical", "--json")
    assert code == 0
    d = _strict_json(out)
    assert d["maneuver"] == "vertical" and d["side"][0] in ("up", "down")


# ---------------------------------------------------------------------------------- bad input
def _missing_horizon(tmp_path):
    data = {k: v for k, v in VALID.items() if k != "horizon"}
    return ["solve", str(_write(tmp_path, data))], "horizon"


def _unknown_key(tmp_path):
    return ["solve", str(_write(tmp_path, VALID | {"bogus_key": 1}))], "bogus_key"


def _bad_vector(tmp_path):
    data = VALID | {"intruders": [{"position": [0, 50, 0], "velocity": [1, 2]}]}
    return ["solve", str(_write(tmp_path, data))], "intruders[0].velocity"


def _missing_file(tmp_path):
    return ["solve", str(tmp_path / "nope.json")], "nope.json"


def _unknown_name(tmp_path):
    return ["solve", "no_such_scenario"], "no_such_scenario"


def _invalid_json(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json", encoding="utf-8")
    return ["solve", str(path)], "invalid JSON"


def _invalid_yaml(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("own: {position: [0, 0, 30], velocity: [5, 0, 0]\nhorizon: 60\n", encoding="utf-8")
    return ["solve", str(path)], "invalid YAML"


def _side_for_maneuver(tmp_path):
    return ["solve", "simulation1", "--side", "up"], "side"


def _free_maneuver(tmp_path):
    # a free maneuver has no passing side to force
    return ["solve", "simulation1", "--maneuver", "free", "--side", "left"], "side"


def _unwritable_out(tmp_path):
    return ["solve", "simulation1", "--out", str(tmp_path / "missing" / "r.json")], "--out"


def _unwritable_plot(tmp_path):
    return ["solve", "simulation1", "--plot", str(tmp_path)], "--plot"


@pytest.mark.parametrize("case", [
    _missing_horizon, _unknown_key, _bad_vector, _missing_file, _unknown_name, _invalid_json,
    _invalid_yaml, _side_for_maneuver, _free_maneuver, _unwritable_out, _unwritable_plot,
], ids=lambda f: f.__name__.strip("_"))
def test_bad_input_exits_2_with_one_line(capsys, tmp_path, case):
    argv, field = case(tmp_path)
    code, out, err = run(capsys, *argv)
    assert code == cli.EXIT_INPUT
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("cvxavoid: error: ")
    assert field in lines[0]
    assert "Traceback" not in err


def test_field_named_first(capsys, tmp_path):
    argv, _ = _bad_vector(tmp_path)
    _, _, err = run(capsys, *argv)
    assert err.startswith("cvxavoid: error: intruders[0].velocity: ")


@pytest.mark.parametrize("argv", [
    [], ["solve"], ["solve", "simulation1", "--solver", "cplex"], ["solve", "simulation1", "-x"],
    ["bogus"],
])
def test_usage_errors_exit_2(capsys, argv):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert out == ""
    # one line, like every other input error, pointing to the command's help
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("cvxavoid: error: ") and "--help')" in err


def test_help_and_version(capsys):
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.strip() == f"cvxavoid {cvxavoid.__version__}"
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "exit codes:" in out and "verification failed" in out
    code, out, _ = run(capsys, "solve", "--help")
    assert code == 0 and "--maneuver" in out and "exit codes:" in out


def test_yaml_error_says_where(capsys, tmp_path):
    argv, _ = _invalid_yaml(tmp_path)
    _, _, err = run(capsys, *argv)
    # the flow mapping opened on line 1 is not closed before line 2 (PyYAML's own marks, 1-based)
    assert "at line 2, column 1" in err and "line 1, column 6" in err


#: Run in a fresh interpreter: the answers that must come at once, then the heavy modules loaded.
_LIGHT_COMMANDS = """
import contextlib, io, json, sys
from cvxavoid import cli
cli.build_parser()
codes = []
for argv in (["--help"], ["--version"], ["solve", "--help"], ["simulate", "--help"],
             ["certify", "--help"], ["bench", "--help"], ["encounter", "--help"],
             ["library", "--help"], ["scenarios"], ["solve"],
             ["solve", "no_such_scenario"],
             ["solve", "simulation1", "--runs", "x"], ["simulate", "simulation1", "--runs", "0"],
             ["solve", sys.argv[1]]):  # a scenario file with an invalid field
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        codes.append(cli.main(argv))
heavy = [m for m in ("numpy", "cvxpy", "scipy", "matplotlib", "clarabel", "osqp", "numba",
                     "casadi", "control") if m in sys.modules]
print(json.dumps({"codes": codes, "heavy": heavy}))
"""


def test_light_commands_do_not_import_the_numerical_stack(tmp_path):
    import os
    import subprocess
    import sys

    bad = _write(tmp_path, VALID | {"intruders": [{"position": [0, 50, 0], "velocity": [1, 2]}]})
    env = {**os.environ, "PYTHONPATH": str(Path(cli.__file__).resolve().parents[1])}
    proc = subprocess.run([sys.executable, "-c", _LIGHT_COMMANDS, str(bad)], capture_output=True,
                          text=True, check=True, env=env)
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["codes"] == [0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 2, 2, 2, 2]
    assert report["heavy"] == []


# ---------------------------------------------------------------------------------- exit codes 3, 4
def _patched_plan(monkeypatch, change):
    real = cvxavoid.api.plan

    def fake(scenario, **kw):
        return change(real(scenario, **kw))

    monkeypatch.setattr(cvxavoid.api, "plan", fake)


def test_verification_failure_exits_4(capsys, monkeypatch):
    def unverified(result):
        ver = dataclasses.replace(result.verification, ok=False, problems=["dynamics residual"])
        return dataclasses.replace(result, verification=ver)

    _patched_plan(monkeypatch, unverified)
    code, out, err = run(capsys, "solve", "simulation1")
    assert code == cli.EXIT_UNVERIFIED
    assert out.startswith("simulation1: optimal")
    assert err.splitlines() == ["cvxavoid: warning: verification failed: dynamics residual"]


def test_solver_error_status_exits_3(capsys, monkeypatch):
    _patched_plan(monkeypatch, lambda r: dataclasses.replace(r, status="solver_error",
                                                             cost=float("nan")))
    code, out, _ = run(capsys, "solve", "simulation1", "--json")
    assert code == cli.EXIT_SOLVER
    assert _strict_json(out)["status"] == "solver_error"


def test_solver_exception_exits_3(capsys, monkeypatch):
    def broken(scenario, **kw):
        raise SolverError("the QP solver crashed", status="NumericalError")

    monkeypatch.setattr(cvxavoid.api, "plan", broken)
    code, out, err = run(capsys, "solve", "simulation1")
    assert code == cli.EXIT_SOLVER and out == ""
    assert err == "cvxavoid: error: the QP solver crashed (status: NumericalError)\n"


# ---------------------------------------------------------------------------------- files
def test_out_writes_the_stdout_json(capsys, tmp_path):
    path = tmp_path / "result.json"
    code, out, err = run(capsys, "solve", "simulation1", "--json", "--out", str(path))
    assert code == 0
    assert path.read_text(encoding="utf-8") == out
    assert _strict_json(out)["status"] == "optimal"
    assert str(path) in err  # the note goes to stderr, stdout stays one JSON document
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # no temp file left


def test_out_with_summary(capsys, tmp_path):
    path = tmp_path / "result.json"
    path.write_text("old", encoding="utf-8")
    code, out, _ = run(capsys, "solve", "no_conflict", "--out", str(path))
    assert code == 0
    assert out.startswith("no_conflict: optimal")
    assert _strict_json(path.read_text(encoding="utf-8"))["conflict"] is False


def test_plot_writes_png(capsys, tmp_path):
    path = tmp_path / "plan.png"
    code, out, _ = run(capsys, "solve", "blocked_end", "--plot", str(path))
    assert code == 1  # infeasible results are plotted too
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert f"wrote plot to {path}" in out


def test_demo_writes_png_in_cwd(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, "demo")
    assert code == 0
    assert out.startswith("simulation1: optimal")
    png = tmp_path / cli.DEMO_PLOT
    assert png.read_bytes().startswith(PNG_MAGIC)
    assert str(png) in out


def test_demo_json_and_plot_path(capsys, tmp_path):
    path = tmp_path / "demo.png"
    code, out, err = run(capsys, "demo", "--json", "--plot", str(path))
    assert code == 0
    d = _strict_json(out)
    assert d["scenario"] == "simulation1" and d["status"] == "optimal"
    assert path.stat().st_size > 0 and str(path) in err


def test_scenarios_lists_bundled(capsys):
    code, out, _ = run(capsys, "scenarios")
    assert code == 0
    lines = out.splitlines()
    assert [ln.split()[0] for ln in lines] == bundled_scenarios()
    sim = next(ln for ln in lines if ln.startswith("simulation1"))
    assert "Simulation I" in sim
    code, out, _ = run(capsys, "scenarios", "--verbose")
    assert code == 0 and "Table 1 vehicle" in out


def test_cli_not_imported_by_package():
    """No other module of the package imports the CLI."""
    pattern = re.compile(r"^\s*(from\s+cvxavoid(\.cli\b|\s+import\s+.*\bcli\b)|"
                         r"import\s+cvxavoid\.cli\b)", re.MULTILINE)
    package = Path(cvxavoid.__file__).parent
    offenders = [p.name for p in package.glob("*.py")
                 if p.name != "cli.py" and pattern.search(p.read_text(encoding="utf-8"))]
    assert offenders == []


def test_solve_free_maneuver_runs_scp(capsys):
    code, out, err = run(capsys, "solve", "simulation1", "--maneuver", "free", "--json")
    assert code == cli.EXIT_OK, err
    data = json.loads(out)
    assert data["status"] == "optimal" and data["maneuver"] == "free"
    assert data["history"] and data["stop_reason"]
    assert data["cost"] < 414.0  # cheaper than the certified lateral plan (414.67)
    assert len(data["control"][0]) == 3 and data["min_separation"] >= 25 * (1 - 1e-4)


def test_certify_one_sided(capsys):
    code, out, err = run(capsys, "certify", "vertical_crossing", "--starts", "4", "--seed", "1", "--json")
    assert code == cli.EXIT_OK, err
    data = json.loads(out)
    for key in ("convex_cost", "nlp_costs", "nlp_best", "gap", "certified"):
        assert key in data
    assert data["certified"] and len(data["nlp_costs"]) == 4
    assert data["nlp_best"] >= data["convex_cost"] * (1 - 1e-6)


def test_certify_rejects_bad_starts(capsys):
    code, out, err = run(capsys, "certify", "simulation1", "--starts", "0")
    assert code == cli.EXIT_INPUT and "--starts" in err


def test_bench_help_is_the_runners(capsys):
    code, out, err = run(capsys, "bench", "--help")
    assert code == 0 and "--quick" in out


def test_closed_pipe_is_not_a_traceback(capsys):
    code, full, _ = run(capsys, "solve", "simulation1", "--json")
    assert code == 0 and len(full) > 2 * 65536  # the premise: more than a pipe buffer
    import subprocess
    import sys

    # the JSON result (~100 KB) exceeds a pipe's buffer, so writing it to a reader that has
    # left must fail with EPIPE: the command still ends cleanly, with exit code 0
    cmd = f"{sys.executable} -m cvxavoid.cli solve simulation1 --json | head -c 10; exit ${{PIPESTATUS[0]}}"
    out = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True)
    assert out.stdout.startswith("{") and len(out.stdout) == 10
    assert "Traceback" not in out.stderr and "BrokenPipe" not in out.stderr
    assert out.returncode == 0
