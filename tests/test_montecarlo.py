"""Tests of the Monte Carlo statistics and the quantile safety margin (cvxavoid.flight.montecarlo)."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from helpers import cached_plan

from cvxavoid.flight.disturbances import Disturbances, StateSigma, Wind
from cvxavoid.flight.montecarlo import (
    MonteCarloStats,
    ProgressBar,
    monte_carlo,
    plan_with_margin,
    quantile_upper_bound,
    run_study,
)
from cvxavoid.flight.simulation import Simulator
from cvxavoid.scenario import load_scenario

#: Noise (5 cm GPS-like) and a 3 m/s wind with gusts, flown at dt = 10 ms to keep tests fast.
DIST = Disturbances(noise=StateSigma.scaled(0.05), wind=Wind(3.0))
DT = 0.01


@pytest.fixture(scope="module")
def sim1():
    return cached_plan("simulation1")  # shared with the other test files


def test_statistics_and_reproducibility(sim1):
    sim = Simulator(sim1, "linear", dt=0.02)
    a = monte_carlo(sim1, runs=12, seed=5, disturbances=DIST, simulator=sim, batch=5)
    b = monte_carlo(sim1, runs=12, seed=5, disturbances=DIST, simulator=sim, batch=12)
    c = monte_carlo(sim1, runs=12, seed=6, disturbances=DIST, simulator=sim)
    np.testing.assert_allclose(a.min_separation, b.min_separation, rtol=1e-12)  # batching-proof
    assert not np.allclose(a.min_separation, c.min_separation)
    r = sim1.scenario.safety_distance
    assert a.runs == 12 and a.safety_distance == r
    assert a.min_separation_p5 == pytest.approx(np.quantile(a.min_separation, 0.05))
    assert a.min_separation_median == pytest.approx(np.median(a.min_separation))
    assert a.loss_of_separation_fraction == pytest.approx(
        np.mean(a.min_separation < r * (1 - 1e-4)))
    te = a.tracking_error
    assert te["p50"] <= te["p90"] <= te["p95"] <= te["p99"] <= te["max"]
    d = json.loads(json.dumps(a.to_dict()))
    assert {"runs", "min_separation_p5", "min_separation_median",
            "loss_of_separation_fraction", "tracking_error"} <= d.keys()


def test_no_disturbance_runs_are_identical(sim1):
    s = monte_carlo(sim1, runs=3, dt=DT)
    assert np.ptp(s.min_separation) == 0.0
    assert s.tracking_error["max"] < 1e-3 * sim1.scenario.safety_distance


def test_quantile_upper_bound():
    x = np.arange(1.0, 101.0)  # 1..100
    assert quantile_upper_bound(x, 0.9, None) == 91.0  # np.quantile(..., method="higher")
    assert quantile_upper_bound(x, 0.9, 0.5) in (90.0, 91.0)
    hi = quantile_upper_bound(x, 0.9, 0.95)
    assert 93.0 <= hi <= 97.0  # binomial(100, 0.9): sd 3
    assert quantile_upper_bound(np.arange(5.0), 0.99, 0.9) == 4.0  # too few runs: the maximum
    with pytest.raises(ValueError):
        quantile_upper_bound(x, 1.0)


def test_quantile_margin_brings_loss_of_separation_to_the_level():
    """Noise + wind on Simulation I: the plan made with r rides the safety sphere and most
    flights lose separation; planned with r + the 90 % tracking-error bound, at most 10 % of
    independent validation flights do."""
    s = load_scenario("simulation1")
    design = plan_with_margin(s, quantile=0.9, runs=40, seed=2, disturbances=DIST, dt=DT)
    assert design.nominal.loss_of_separation_fraction > 0.3
    assert design.margin > 0.05
    assert design.planned_safety_distance == pytest.approx(s.safety_distance + design.margin)
    assert design.plan.scenario.safety_distance == pytest.approx(design.planned_safety_distance)
    assert design.validation.seed != design.nominal.seed
    assert design.validation.safety_distance == s.safety_distance
    assert design.validation.loss_of_separation_fraction <= 1 - 0.9
    assert design.met
    d = json.loads(json.dumps(design.to_dict()))
    assert d["met"] is True and d["validation"]["runs"] == 40


def test_margin_infeasible_raises():
    with pytest.raises(ValueError, match="infeasible"):
        plan_with_margin(load_scenario("blocked_end"), runs=2, dt=DT)


def test_progress_bar():
    buf = io.StringIO()
    with ProgressBar(10, "runs", enabled=True, stream=buf) as bar:
        for k in range(11):
            bar.update(k)
    out = buf.getvalue()
    assert "runs [" in out and "100% 10/10" in out and out.endswith("\n")
    quiet = io.StringIO()  # not a terminal: silent unless asked
    with ProgressBar(10, stream=quiet) as bar:
        bar.update(5)
    assert quiet.getvalue() == ""


def test_monte_carlo_progress_on_request(sim1, capsys):
    monte_carlo(sim1, runs=2, dt=0.05, disturbances=DIST, progress=True, label="mc")
    err = capsys.readouterr().err
    assert "mc [" in err and "2/2" in err


def test_study_json_keys(sim1):
    study = run_study(sim1, plant="linear", disturbances=DIST, runs=4, seed=1, dt=DT)
    d = json.loads(json.dumps(study.to_dict()))
    for k in ("open_loop_max_deviation", "closed_loop_max_deviation",
              "closed_loop_min_separation", "runs", "min_separation_p5",
              "min_separation_median", "loss_of_separation_fraction"):
        assert k in d and d[k] is not None
    assert d["runs"] == 4
    assert math.isfinite(d["closed_loop_min_separation"])
    assert isinstance(study.stats, MonteCarloStats)
    assert "monte carlo: 4 runs" in study.summary()
