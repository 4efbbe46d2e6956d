"""Tests of ``cvxavoid simulate`` (run in-process through cvxavoid.cli.main)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers import run_cli as run
from helpers import strict_json as _strict_json

from cvxavoid import cli

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FAST = ("--dt", "0.02")






def test_simulate_simulation1_json(capsys):
    code, out, err = run(capsys, "simulate", "simulation1", "--json", *FAST)
    assert code == cli.EXIT_OK
    assert err == ""
    d = _strict_json(out)
    r = d["safety_distance"]
    assert d["status"] == "optimal" and d["plant"] == "linear" and d["attitude_limit"] is None
    assert d["closed_loop_max_deviation"] <= 1e-3 * r
    assert d["open_loop_max_deviation"] > 0
    assert d["closed_loop_min_separation"] >= r * (1 - 1e-4)
    assert d["runs"] == 1 and "loss_of_separation_fraction" not in d


def test_simulate_nonlinear_monte_carlo(capsys, tmp_path):
    out_file = tmp_path / "sim.json"
    code, out, err = run(capsys, "simulate", "simulation1", "--plant", "nonlinear", "--noise",
                         "0.02", "--wind", "2", "--runs", "4", "--seed", "3", "--json",
                         "--out", str(out_file), *FAST)
    assert code == cli.EXIT_OK
    d = _strict_json(out)
    assert d == _strict_json(out_file.read_text())
    assert d["plant"] == "nonlinear" and d["attitude_limit"] == 0.3
    assert d["runs"] == 4 and d["seed"] == 3
    for k in ("min_separation_p5", "min_separation_median", "loss_of_separation_fraction",
              "open_loop_max_deviation", "closed_loop_max_deviation",
              "closed_loop_min_separation"):
        assert isinstance(d[k], float)
    assert 0.0 <= d["loss_of_separation_fraction"] <= 1.0
    assert d["disturbances"]["wind"]["speed"] == 2.0
    assert "wrote JSON result" in err


def test_simulate_summary_and_plot(capsys, tmp_path):
    png = tmp_path / "fig7.png"
    code, out, err = run(capsys, "simulate", "simulation1", "--runs", "3", "--noise", "0.02",
                         "--plot", str(png), *FAST)
    assert code == cli.EXIT_OK
    assert "open loop:" in out and "closed loop:" in out and "monte carlo: 3 runs" in out
    assert f"wrote plot to {png}" in out
    assert png.read_bytes()[:8] == PNG_MAGIC
    # a loss of separation comes with why: the plan itself passes at r
    loss = float(re.search(r"loss of separation in ([\d.]+) % of runs", out).group(1))
    closed = float(re.search(r"closed loop: .* min separation ([\d.]+) m", out).group(1))
    lost = loss > 0 or closed < 25.0 * (1 - 1e-4)  # simulation1: r = 25 m
    assert ("note: the plan passes at r itself" in out) == lost


def test_attitude_limit_option(capsys):
    code, out, _ = run(capsys, "simulate", "simulation1", "--attitude-limit", "0.5", "--json",
                       *FAST)
    assert code == cli.EXIT_OK
    assert _strict_json(out)["attitude_limit"] == 0.5
    code, out, _ = run(capsys, "simulate", "no_conflict", "--plant", "nonlinear",
                       "--attitude-limit", "none", "--json", *FAST)
    assert code == cli.EXIT_OK
    assert _strict_json(out)["attitude_limit"] is None


def test_infeasible_plan_is_reported_not_flown(capsys):
    code, out, _ = run(capsys, "simulate", "blocked_end", "--json")
    assert code == cli.EXIT_INFEASIBLE
    d = _strict_json(out)
    assert d["status"] == "infeasible" and "closed_loop_min_separation" not in d


@pytest.mark.parametrize("args", [
    ("--noise", "-1"), ("--wind", "nan"), ("--runs", "0"), ("--runs", "2.5"), ("--seed", "-3"),
    ("--dt", "0"), ("--attitude-limit", "2"), ("--plant", "rigid"), ("--integrator", "euler"),
])
def test_bad_options_exit_2(capsys, args):
    code, out, err = run(capsys, "simulate", "simulation1", *args)
    assert code == cli.EXIT_INPUT
    assert out == ""
    assert err.strip()


def test_runs_without_a_disturbance_are_refused(capsys):
    # every run would be the same flight; refused before anything is planned
    code, out, err = run(capsys, "simulate", "simulation1", "--runs", "5")
    assert code == cli.EXIT_INPUT and out == ""
    assert err.splitlines() == [err.strip()] and err.startswith("cvxavoid: error: --runs: ")
    assert "same flight" in err


def test_bad_scenario_and_unwritable_plot(capsys, tmp_path):
    code, out, err = run(capsys, "simulate", "no_such_scenario")
    assert code == cli.EXIT_INPUT and out == "" and err.startswith("cvxavoid: error:")
    code, out, err = run(capsys, "simulate", "simulation1", "--plot",
                         str(Path(tmp_path) / "missing" / "x.png"))
    assert code == cli.EXIT_INPUT and out == "" and "does not exist" in err
