"""A fresh plan's discretization on very fast intruders: within the accuracy target.

The encounter below is number 287 of ``python -m benchmarks.random_encounters --count 500
--seed 0`` (a 74 m/s intruder crossing the lateral axis; its 2.68 s window sweeps the keep-out
centre 187 m along it), written out from its numbers. Before, the fresh plan cost 25 333, 6.1 %
above the fine-grid reference (23 873): the sample beside each window edge was bounded by the
intruder's centre there although the edge itself was a sample (+5.5 %), and the 0.84 s fine
segments could not follow the saturated input switches (+0.6 %).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cvxavoid.convex import bounds
from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.evidence.reference import reference_solve
from cvxavoid.scenario import Scenario, load_scenario
from cvxavoid.transcription import discretization as dz
from cvxavoid.transcription.model import channel_model

FAST_LATERAL = {
    "own": {"position": [0.0, 0.0, 0.0], "velocity": [5.0, 0.0, 0.0]},
    "intruders": [{"position": [-598.323160605291, -2220.581352190463, -1.3188008056759721],
                   "velocity": [23.62515608623133, 70.00963600141284, 0.0]}],
    "safety_distance": 25.0, "horizon": 60.0, "maneuver": "lateral",
}


@pytest.fixture(scope="module")
def fast():
    return Scenario.from_dict(FAST_LATERAL, name="fast_lateral")


@pytest.fixture(scope="module")
def fast_plan(fast):
    return Planner(fast, fast=True).solve()


def test_fresh_plan_within_accuracy_target(fast, fast_plan):
    # the independent fine-grid ZOH reference (its own grid, no planner code) on the plan's side
    ref = reference_solve(fast, sides=tuple(fast_plan.side))
    assert fast_plan.status == "optimal" and fast_plan.verification.ok
    assert fast_plan.verification.min_separation >= fast.safety_distance * (1 - 1e-6)
    assert ref.cost <= fast_plan.cost <= 1.005 * ref.cost  # the 0.5 % target


def test_resolve_on_simulation1_planner_is_the_fresh_plan(fast, fast_plan):
    # Simulation I's planner has the 0.84 s segments: it must not keep them for this window
    again = Planner(load_scenario("simulation1"), fast=True).solve(fast)
    assert again.status == "optimal"
    assert again.cost == pytest.approx(fast_plan.cost, rel=1e-6)
    assert again.mesh["min_segment_s"] == pytest.approx(fast_plan.mesh["min_segment_s"])


@pytest.mark.parametrize("use_kernel", [False, True])
def test_sample_beside_an_edge_is_free_only_when_the_edge_is_a_sample(fast, use_kernel):
    ko = analyze(fast, 1).keepouts[0]
    h = 0.05
    inner = np.linspace(ko.t_in, ko.t_out, 40)
    on_edges = np.concatenate(([ko.t_in - h], inner, [ko.t_out + h]))
    # the same neighbours, no sample at either edge
    off_edges = np.concatenate(([ko.t_in - h], inner[:-1] + 0.5 * (inner[1] - inner[0]), [ko.t_out + h]))
    if use_kernel and not bounds.warm_up():
        pytest.skip("numba not installed")
    rows, _, _, rho = bounds._sample(ko, on_edges, True, use_kernel)
    assert (rows.start, rows.stop) == (1, len(on_edges) - 1)  # the two samples beside are free
    assert rho[0] == pytest.approx(0.0, abs=1e-6)  # the first bounded row is the edge
    rows, *_ = bounds._sample(ko, off_edges, True, use_kernel)
    assert (rows.start, rows.stop) == (0, len(off_edges))  # both neighbours bounded


def test_twin_and_kernel_agree_beside_edges(fast):
    if not bounds.warm_up():
        pytest.skip("numba not installed")
    ko = analyze(fast, 1).keepouts[0]
    rng = np.random.default_rng(0)
    grid = np.sort(np.concatenate((rng.uniform(ko.t_in - 1, ko.t_out + 1, 60), [ko.t_in, ko.t_out])))
    for t in (grid, grid[1:-1], grid[grid != ko.t_in]):
        a, b = bounds._sample(ko, t, True, False), bounds._sample(ko, t, True, True)
        assert a[0] == b[0]
        for x, y in zip(a[1:], b[1:], strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


def test_fine_segment_rule(fast):
    sc = load_scenario("simulation1")
    lat = channel_model(sc.vehicle, "lateral", sc.input_limits)
    vert = channel_model(sc.vehicle, "vertical", sc.input_limits)
    tc_lat, _ = dz.time_scales(sc, lat)
    tc_vert, _ = dz.time_scales(sc, vert)
    base = min(dz.SEGMENT_TIMES * tc_lat, dz.MAX_SEGMENT)
    ko = analyze(fast, 1).keepouts[0]
    window = ko.t_out - ko.t_in
    # the bundled windows (5-17 s) keep the default; this 2.68 s one gets half of it
    assert dz.fine_segment(tc_lat, analyze(sc, 1).keepouts) == base
    assert dz.fine_segment(tc_lat, [ko]) == base / 2
    assert base / 2 <= window / dz.WINDOW_SEGMENTS < base
    # shorter windows than SEGMENT_TIMES tc: a quarter at most (the model's own response time)
    assert dz.fine_segment(tc_lat, [replace(ko, t_out=ko.t_in + 0.3)]) == base / 4
    # the vertical channel's segment (capped at 0.85 s) is below 6 tc / 4: never halved
    assert dz.fine_segment(tc_vert, [ko]) == min(dz.SEGMENT_TIMES * tc_vert, dz.MAX_SEGMENT)
    # an explicit segment_duration is kept
    own = fast.replace(discretization={"segment_duration": 0.8})
    assert dz.resolution(own, lat, [ko])[0]["segment_duration"] == 0.8
