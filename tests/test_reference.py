"""Tests of the independent fine-grid ZOH reference (:mod:`cvxavoid.evidence.reference`).

The checks below re-derive everything they compare against (model matrices, propagation,
cost integral, 3-D separation) without using the module's internals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from cvxavoid.evidence.reference import (
    ReferenceSolution,
    keepout_window,
    reference_solve,
    zoh_discretize,
)
from cvxavoid.exceptions import ProblemError
from cvxavoid.scenario import InputLimits, Scenario, Track, Vehicle

# ------------------------------------------------------------------------------------------
# Scenarios
# ------------------------------------------------------------------------------------------


def sim1(**kw) -> Scenario:
    """The paper's Simulation I (lateral maneuver, default vehicle, limits and weights)."""
    return Scenario(
        own=Track((0.0, -90.0, 30.0), (0.0, 3.536, 0.0)),
        intruders=(Track((-120.0, 0.0, 30.0), (3.536, 0.0, 0.0)),),
        safety_distance=25.0,
        horizon=60.0,
        **kw,
    )


def mirror_pair() -> tuple[Scenario, Scenario]:
    """Two encounters that are mirror images of each other in the plane y = 0."""
    own = Track((0.0, 0.0, 0.0), (5.0, 0.0, 0.0))
    a = Scenario(
        own=own,
        intruders=(Track((95.0, 123.0, 0.0), (2.0, -4.0, 0.0)),),
        safety_distance=25.0,
        horizon=60.0,
    )
    b = Scenario(
        own=own,
        intruders=(Track((95.0, -123.0, 0.0), (2.0, 4.0, 0.0)),),
        safety_distance=25.0,
        horizon=60.0,
    )
    return a, b


def head_on_vertical(**kw) -> Scenario:
    """Head-on encounter at equal altitude, avoided vertically."""
    return Scenario(
        own=Track((0.0, 0.0, 30.0), (5.0, 0.0, 0.0)),
        intruders=(Track((300.0, 0.0, 30.0), (-5.0, 0.0, 0.0)),),
        safety_distance=25.0,
        horizon=60.0,
        maneuver="vertical",
        **kw,
    )


def hover_at_end(x: float = 300.0) -> Scenario:
    """A hovering intruder at (or near) the end point of the own route."""
    return Scenario(
        own=Track((0.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
        intruders=(Track((x, 0.0, 0.0), (0.0, 0.0, 0.0)),),
        safety_distance=10.0,
        horizon=60.0,
    )


MIRROR = {"left": "right", "right": "left", "up": "down", "down": "up", None: None}

# ------------------------------------------------------------------------------------------
# Independent model, propagation and geometry (no use of cvxavoid.evidence.reference internals)
# ------------------------------------------------------------------------------------------


def channel(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, e): continuous channel model and deviation direction, from the paper's eq. (1)."""
    veh = sc.vehicle
    if sc.maneuver == "lateral":
        a = np.array([[0, 1, 0, 0], [0, 0, -veh.gravity, 0], [0, 0, 0, 1], [0, 0, 0, 0]], float)
        b = np.array([0, 0, 0, veh.arm_length / veh.inertia[0]], float)
        h = sc.heading
        e = np.array([-h[1], h[0], 0.0])
    else:
        a = np.array([[0, 1], [0, 0]], float)
        b = np.array([0, 1.0 / veh.mass])
        e = np.array([0.0, 0.0, 1.0])
    return a, b, e


def propagate(sc: Scenario, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """States at the grid times under the piecewise-constant control ``u`` (expm per step)."""
    a, b, _ = channel(sc)
    n = a.shape[0]
    f = np.zeros((n + 1, n + 1))
    f[:n, :n] = a
    f[:n, n] = b
    x = np.zeros((t.size, n))
    for k, h in enumerate(np.diff(t)):
        ex = scipy.linalg.expm(f * h)
        x[k + 1] = ex[:n, :n] @ x[k] + ex[:n, n] * u[k]
    return x


def separation(sc: Scenario, t: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Minimum 3-D distance to any intruder at each time, own UAV at route + d e."""
    _, _, e = channel(sc)
    own = sc.own.at(t) + d[:, None] * e[None, :]
    dist = [np.linalg.norm(own - intr.at(t), axis=1) for intr in sc.intruders]
    return np.min(dist, axis=0)


# ------------------------------------------------------------------------------------------
# Shared solutions (module scope keeps the file fast)
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim1_solution() -> ReferenceSolution:
    return reference_solve(sim1())


@pytest.fixture(scope="module")
def vertical_solution() -> ReferenceSolution:
    return reference_solve(head_on_vertical())


# ------------------------------------------------------------------------------------------
# Tests
# ------------------------------------------------------------------------------------------


def test_no_intruders_is_free():
    sc = Scenario(own=Track((0, 0, 0), (5, 0, 0)), intruders=(), safety_distance=25, horizon=60)
    res = reference_solve(sc)
    assert res.status == "optimal"
    assert res.cost == 0.0
    assert res.sides == ()
    assert res.t[0] == 0.0 and res.t[-1] == 60.0
    assert np.all(res.deviation == 0.0) and np.all(res.control == 0.0)


def test_no_window_is_free():
    # Passes 40 m to the side (r = 25): the perpendicular distance never drops below r.
    sc = Scenario(
        own=Track((0, 0, 0), (5, 0, 0)),
        intruders=(Track((300, 0, 40), (-5, 0, 0)),),
        safety_distance=25,
        horizon=60,
        maneuver="lateral",
    )
    assert keepout_window(sc, 0) is None
    res = reference_solve(sc)
    assert res.status == "optimal" and res.cost == 0.0 and res.sides == (None,)
    assert res.candidates == (((None,), "optimal", 0.0),)
    # An explicit side for an intruder without window is ignored.
    assert reference_solve(sc, sides=("left",)).sides == (None,)


def test_keepout_window_geometry():
    # Simulation I: perpendicular offset 90 - 3.536 t must be below 25 in magnitude.
    lo, hi = keepout_window(sim1(), 0)
    assert lo == pytest.approx(65.0 / 3.536, rel=1e-12)
    assert hi == pytest.approx(115.0 / 3.536, rel=1e-12)
    # Vertical maneuver: the distance is measured in the horizontal plane.
    lo, hi = keepout_window(head_on_vertical(), 0)
    assert (lo, hi) == pytest.approx((27.5, 32.5), rel=1e-12)


def test_invalid_requests_raise():
    with pytest.raises(ProblemError):
        reference_solve(sim1().replace(maneuver="free"))
    with pytest.raises(ProblemError):
        reference_solve(sim1(), sides=("up",))
    with pytest.raises(ProblemError):
        reference_solve(sim1(), sides=("left", "right"))
    with pytest.raises(ProblemError):
        reference_solve(sim1(), dt_fine=0.0)


def test_sim1_costs_per_side(sim1_solution):
    res = sim1_solution
    costs = {c[0]: (c[1], c[2]) for c in res.candidates}
    print(
        f"\nSimulation I reference: left {costs[('left',)][1]:.4f}, "
        f"right {costs[('right',)][1]:.4f}, {res.t.size - 1} steps, "
        f"{res.solve_time:.2f} s (both sides)"
    )
    assert res.status == "optimal"
    assert set(costs) == {("left",), ("right",)}
    assert all(st == "optimal" for st, _ in costs.values())
    assert res.sides == ("right",)
    assert res.cost == min(c for _, c in costs.values())
    # Regression values measured with this reference (grid-converged to ~1e-6).
    assert res.cost == pytest.approx(414.538, rel=2e-5)
    assert costs[("left",)][1] == pytest.approx(196702.0, rel=2e-5)
    # An explicit side gives the same problem.
    single = reference_solve(sim1(), sides="right")
    assert single.candidates == ((("right",), "optimal", single.cost),)
    assert single.cost == pytest.approx(res.cost, rel=1e-9)


@pytest.mark.parametrize("which", ["sim1", "vertical"])
def test_constraints_hold_on_resimulation(which, sim1_solution, vertical_solution):
    sc, res = (
        (sim1(), sim1_solution) if which == "sim1" else (head_on_vertical(), vertical_solution)
    )
    assert res.status == "optimal"
    x = propagate(sc, res.t, res.control)
    r = sc.safety_distance
    # The returned deviation is the propagated one; the end state is the equilibrium.
    assert np.max(np.abs(x[:, 0] - res.deviation)) < 1e-6 * r
    assert np.max(np.abs(x[-1] / np.max(np.abs(x), axis=0))) < 1e-7
    assert res.deviation[0] == pytest.approx(0.0, abs=1e-9 * r)
    # Keep-out at every grid time (3-D distance, all intruders).
    assert np.min(separation(sc, res.t, x[:, 0])) >= r * (1.0 - 1e-8)
    # Input limits.
    lo, hi = sc.input_limits.for_channel(sc.maneuver)
    tol = 1e-7 * max(abs(lo), abs(hi))
    assert np.all(res.control >= lo - tol) and np.all(res.control <= hi + tol)
    # The side is the direction of the deviation while in conflict.
    lo_w, hi_w = keepout_window(sc, 0)
    inside = (res.t > lo_w) & (res.t < hi_w)
    closest = np.argmin(separation(sc, res.t, np.zeros_like(res.t)))
    sign = np.sign(res.deviation[closest])
    assert inside[closest]
    assert sign == (1.0 if res.sides[0] in ("left", "up") else -1.0)


def test_separation_between_grid_points(sim1_solution):
    # The keep-out is imposed at grid times only; between them the exact ZOH trajectory may
    # dip in by O(dt^2). Measure it on 8 sub-samples per step near the conflict.
    sc, res = sim1(), sim1_solution
    a, b, _ = channel(sc)
    n = a.shape[0]
    f = np.zeros((n + 1, n + 1))
    f[:n, :n], f[:n, n] = a, b
    x = propagate(sc, res.t, res.control)
    lo_w, hi_w = keepout_window(sc, 0)
    ts, ds = [], []
    for k in np.flatnonzero((res.t[:-1] > lo_w - 1) & (res.t[:-1] < hi_w + 1)):
        h = res.t[k + 1] - res.t[k]
        for s in np.linspace(0.0, h, 9)[1:-1]:
            ex = scipy.linalg.expm(f * s)
            ts.append(res.t[k] + s)
            ds.append((ex[:n, :n] @ x[k] + ex[:n, n] * res.control[k])[0])
    dense_min = np.min(separation(sc, np.array(ts), np.array(ds)))
    print(f"\nSimulation I: min separation between grid points {dense_min:.6f} m")
    assert dense_min > sc.safety_distance - 1e-3


@pytest.mark.parametrize(
    ("scenario", "dt_fine"),
    [(sim1(), 0.04), (head_on_vertical(), 0.08)],
    ids=["lateral", "vertical"],
)
def test_zoh_cost_matches_solve_ivp(scenario, dt_fine):
    res = reference_solve(scenario, dt_fine=dt_fine)
    assert res.status == "optimal"
    a, b, _ = channel(scenario)
    n = a.shape[0]
    w = scenario.weights

    def rhs(_t, y, u):
        dx = a @ y[:n] + b * u
        return np.concatenate([dx, [0.5 * (w.deviation * y[0] ** 2 + w.input * u**2)]])

    y = np.zeros(n + 1)
    xs = [y[:n].copy()]
    for k, u in enumerate(res.control):
        sol = solve_ivp(
            rhs,
            (res.t[k], res.t[k + 1]),
            y,
            args=(float(u),),
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        y = sol.y[:, -1]
        xs.append(y[:n].copy())
    xs = np.array(xs)
    rel = abs(y[n] - res.cost) / res.cost
    print(f"\n{scenario.maneuver}: ZOH cost {res.cost:.9f}, solve_ivp {y[n]:.9f}, rel {rel:.1e}")
    # Measured ~1e-14; a left-rectangle cost rule would give ~2e-9 (lateral), 1e-6 (vertical).
    assert rel < 1e-10
    assert np.max(np.abs(xs[:, 0] - res.deviation)) < 1e-6 * scenario.safety_distance


@pytest.mark.parametrize("h", [0.005, 0.3, 2.0])
@pytest.mark.parametrize("maneuver", ["lateral", "vertical"])
def test_zoh_step_matrices_match_solve_ivp(maneuver, h):
    sc = sim1(maneuver=maneuver)
    a, b, _ = channel(sc)
    n = a.shape[0]
    rng = np.random.default_rng(7)
    x0 = rng.normal(size=n)
    u = float(rng.normal())
    q = np.diag([10.0] + [0.0] * (n - 1) + [1.0])
    ad, bd, qd = zoh_discretize(a, b[:, None], q, h)

    def rhs(_t, y):
        z = np.concatenate([y[:n], [u]])
        return np.concatenate([a @ y[:n] + b * u, [z @ q @ z]])

    sol = solve_ivp(
        rhs, (0.0, h), np.concatenate([x0, [0.0]]), method="DOP853", rtol=1e-13, atol=1e-14
    )
    z0 = np.concatenate([x0, [u]])
    np.testing.assert_allclose(ad @ x0 + bd[:, 0] * u, sol.y[:n, -1], rtol=1e-10, atol=1e-10)
    assert z0 @ qd @ z0 == pytest.approx(sol.y[n, -1], rel=1e-10)
    np.testing.assert_allclose(qd, qd.T, atol=0)
    assert np.linalg.eigvalsh(qd).min() > -1e-12 * np.abs(qd).max()


def test_mirror_symmetry():
    a, b = mirror_pair()
    ra, rb = reference_solve(a), reference_solve(b)
    assert ra.status == rb.status == "optimal"
    print(f"\nmirror: cost {ra.cost:.6f} ({ra.sides[0]}) vs {rb.cost:.6f} ({rb.sides[0]})")
    assert rb.sides == tuple(MIRROR[s] for s in ra.sides)
    assert rb.cost == pytest.approx(ra.cost, rel=1e-7)
    ca = {c[0]: c[2] for c in ra.candidates}
    cb = {c[0]: c[2] for c in rb.candidates}
    for sides, cost in ca.items():
        assert cb[tuple(MIRROR[s] for s in sides)] == pytest.approx(cost, rel=1e-7)
    np.testing.assert_allclose(rb.deviation, -ra.deviation, atol=1e-6 * 25)


def test_vertical_symmetric_limits_give_symmetric_costs():
    veh = Vehicle()
    lim = InputLimits(
        lateral=(-1.0, 1.0), vertical=(-0.5 * veh.weight, 0.5 * veh.weight), along_track=(-1.0, 1.0)
    )
    res = reference_solve(head_on_vertical(input_limits=lim), dt_fine=0.04)
    costs = {c[0][0]: c[2] for c in res.candidates}
    assert costs["up"] == pytest.approx(costs["down"], rel=1e-7)
    # With the paper's asymmetric thrust limits [-m g, 0.5 m g] the sides differ.
    res = reference_solve(head_on_vertical(), dt_fine=0.04)
    costs = {c[0][0]: c[2] for c in res.candidates}
    assert abs(costs["up"] - costs["down"]) > 1e-3 * costs["up"]


def test_discretization_convergence_vertical():
    # A clean second-order case: halving dt_fine shrinks the change in cost every time.
    dts = [0.16, 0.08, 0.04, 0.02, 0.01]
    costs = [reference_solve(head_on_vertical(), sides=("up",), dt_fine=dt).cost for dt in dts]
    changes = np.abs(np.diff(costs)) / costs[-1]
    print("\nvertical up: dt, cost, rel change to next:")
    for dt, c, ch in zip(dts, costs, [*changes, math.nan], strict=True):
        print(f"  {dt:<6} {c:.7f} {ch:.2e}")
    assert np.all(np.diff(changes) < 0)
    # Default grid (0.02 s) within 1e-5 of the finest.
    default = reference_solve(head_on_vertical(), sides=("up",)).cost
    assert abs(default - costs[-1]) / costs[-1] < 1e-5


def test_discretization_convergence_lateral():
    sc = sim1()
    dts = [0.16, 0.04, 0.0025]
    costs = {dt: reference_solve(sc, sides=("right",), dt_fine=dt).cost for dt in dts}
    default = reference_solve(sc, sides=("right",)).cost
    finest = costs[0.0025]
    errs = {dt: abs(c - finest) / finest for dt, c in costs.items()}
    print(
        "\nSimulation I right: rel. difference to dt = 0.0025: "
        + ", ".join(f"dt {dt}: {errs[dt]:.1e}" for dt in dts[:-1])
        + f", default: {abs(default - finest) / finest:.1e}"
    )
    assert errs[0.16] > errs[0.04]
    assert abs(default - finest) / finest < 1e-5


def test_margin_and_coarse_grid_do_not_matter():
    sc = head_on_vertical()
    base = reference_solve(sc, sides=("up",), dt_fine=0.04).cost
    wider = reference_solve(sc, sides=("up",), dt_fine=0.04, margin=16.0).cost
    finer_coarse = reference_solve(sc, sides=("up",), dt_fine=0.04, growth=1.03, max_step=0.2).cost
    assert wider == pytest.approx(base, rel=1e-8)
    assert finer_coarse == pytest.approx(base, rel=1e-8)


def test_two_intruders_enumerate_four_combinations():
    own = Track((0.0, 0.0, 0.0), (5.0, 0.0, 0.0))
    sc = Scenario(
        own=own,
        intruders=(
            Track((100.0, 60.0, 0.0), (0.0, -3.0, 0.0)),  # crosses near t = 20
            Track((225.0, -90.0, 0.0), (0.0, 2.0, 0.0)),  # crosses near t = 45
            Track((0.0, 0.0, 500.0), (0.0, 0.0, 0.0)),
        ),  # 500 m above: no window
        safety_distance=15.0,
        horizon=60.0,
    )
    res = reference_solve(sc, dt_fine=0.02)
    assert res.status == "optimal"
    assert len(res.candidates) == 4
    assert {c[0][2] for c in res.candidates} == {None}
    assert all(c[1] == "optimal" for c in res.candidates)
    assert res.cost == min(c[2] for c in res.candidates)
    assert res.sides[2] is None
    # Two separate fine regions with a coarse gap between them.
    steps = np.diff(res.t)
    assert steps.max() > 10 * 0.02 and steps.min() < 0.021
    assert np.min(separation(sc, res.t, res.deviation)) >= 15.0 * (1 - 1e-8)


def test_infeasible_hover_at_route_end():
    res = reference_solve(hover_at_end(300.0))
    assert res.status == "infeasible"
    assert math.isnan(res.cost)
    assert res.sides == (None,)
    assert [c[1] for c in res.candidates] == ["infeasible", "infeasible"]
    assert np.all(np.isnan(res.deviation))


def test_infeasible_without_boundary_certificate():
    # Window ends exactly at T: d(T) = 0 is allowed, but just before T the bound needs
    # d ~ 10 sqrt(T - t), which no trajectory ending at rest can meet (phase-1 LP path).
    res = reference_solve(hover_at_end(290.0), dt_fine=0.02)
    assert res.status == "infeasible"
    # Moving the intruder back makes it feasible, symmetric in the sides.
    ok = reference_solve(hover_at_end(280.0), dt_fine=0.02)
    assert ok.status == "optimal"
    c = [x[2] for x in ok.candidates]
    assert c[0] == pytest.approx(c[1], rel=1e-7)
