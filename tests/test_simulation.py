"""Tests of the plants, disturbances and the simulator (cvxavoid.flight.plants / disturbances /
simulation): RK4 accuracy, equilibria, small-angle agreement, the paper's Fig. 7, the nonlinear
closed loop on every bundled encounter, saturation and reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import cached_plan

from cvxavoid.api import plan
from cvxavoid.encounter.geometry import route_frame
from cvxavoid.flight.disturbances import Disturbances, StateSigma, Wind
from cvxavoid.flight.plants import (
    MIXER,
    LinearPlant,
    QuadrotorPlant,
    generalized_inputs,
    make_plant,
    motor_forces,
)
from cvxavoid.flight.simulation import (
    NONLINEAR_ATTITUDE_LIMIT,
    PlanReference,
    Simulator,
    flight_scenario,
    rk4,
    simulate,
    step_grid,
)
from cvxavoid.scenario import Scenario, bundled_scenarios, load_scenario


@pytest.fixture(scope="module")
def sim1():
    return cached_plan("simulation1")  # shared with the other test files


@pytest.fixture(scope="module")
def sim1_linear(sim1):
    return Simulator(sim1, "linear")


def _quad(scenario: Scenario | None = None, **kw) -> QuadrotorPlant:
    s = scenario or load_scenario("simulation1")
    return make_plant("nonlinear", s, route_frame(s), **kw)


# ------------------------------------------------------------------------------ integrators
def test_rk4_harmonic_oscillator_fourth_order():
    """x'' = -w^2 x over 5 periods: RK4 error against cos / sin, and its order."""
    w = 2.0 * np.pi

    def f(t, x):
        return np.array([x[1], -w * w * x[0]])

    errs = []
    for n in (500, 1000):
        t = np.linspace(0.0, 5.0, n + 1)
        x = rk4(f, t, [1.0, 0.0])
        exact = np.stack([np.cos(w * t), -w * np.sin(w * t)], axis=1)
        errs.append(np.abs(x - exact).max())
    assert errs[0] < 2e-4
    assert 14.0 < errs[0] / errs[1] < 18.0  # 2^4


def test_rk4_double_integrator_is_exact_for_cubic_forcing():
    """x'' = u(t) with u cubic: RK4's quadrature is exact, the solution to round-off."""
    def f(t, x):
        return np.array([x[1], 1.0 + t - 0.5 * t**2 + 0.1 * t**3])

    t = np.linspace(0.0, 2.0, 21)
    x = rk4(f, t, [0.0, 0.0])
    pos = t**2 / 2 + t**3 / 6 - 0.5 * t**4 / 12 + 0.1 * t**5 / 20
    assert np.abs(x[:, 0] - pos).max() < 1e-4  # 5th-degree position: O(h^4) only in x
    vel = t + t**2 / 2 - 0.5 * t**3 / 3 + 0.1 * t**4 / 4
    assert np.abs(x[:, 1] - vel).max() < 1e-12


def test_step_grid_lands_on_breaks():
    breaks = [0.0, 0.33, 1.0, 1.2345, 3.0]
    t = step_grid(3.0, 0.1, breaks)
    assert t[0] == 0.0 and t[-1] == 3.0
    assert np.all(np.diff(t) <= 0.1 + 1e-12) and np.all(np.diff(t) > 0)
    for b in breaks:
        assert np.min(np.abs(t - b)) == 0.0


# ------------------------------------------------------------------------------ plants
def test_mixer_is_eq2_and_invertible():
    F = np.array([1.0, 2.0, 3.0, 4.0])
    U = generalized_inputs(F)
    np.testing.assert_allclose(U, [10.0, 4 - 2, 3 - 1, 2 + 4 - 3 - 1])
    np.testing.assert_allclose(motor_forces(U), F)
    np.testing.assert_allclose(MIXER @ F, U)


def test_hover_equilibrium():
    q = _quad()
    X, U = q.equilibrium()
    m, g = q.vehicle.mass, q.vehicle.gravity
    np.testing.assert_allclose(motor_forces(U), [m * g / 4] * 4)
    np.testing.assert_allclose(q.derivative(0.0, X, U), 0.0, atol=1e-14)
    # the hover forces themselves
    U = generalized_inputs(np.full(4, m * g / 4))
    np.testing.assert_allclose(q.derivative(0.0, X, U), 0.0, atol=1e-14)


@pytest.mark.parametrize("drag", [0.0, 0.1])
def test_constant_velocity_equilibrium(drag):
    q = _quad(drag=drag)
    X, U = q.equilibrium((3.0, -4.0, 0.5), yaw=0.7, position=(1.0, 2.0, 3.0))
    dX = q.derivative(0.0, X, U)
    np.testing.assert_allclose(dX[:3], [3.0, -4.0, 0.5])
    np.testing.assert_allclose(dX[3:], 0.0, atol=1e-13)
    if drag == 0.0:
        np.testing.assert_allclose(X[6:8], 0.0, atol=1e-15)  # level at any speed without drag
    else:
        tilt = np.arccos(np.cos(X[6]) * np.cos(X[7]))
        assert U[0] > q.vehicle.weight
        assert tilt == pytest.approx(np.arctan(drag * np.hypot(3.0, 4.0) / q.vehicle.weight),
                                     rel=0.05)


def test_motor_forces_are_clipped_non_negative():
    q = _quad()
    U = np.array([1.0, 5.0, 0.0, 0.0])  # asks for F2 < 0
    assert np.all(motor_forces(q.applied_inputs(U)) >= 0.0)
    np.testing.assert_allclose(q.applied_inputs(np.array([-3.0, 0, 0, 0])), 0.0)


@pytest.mark.parametrize("name", ["simulation1", "oblique_left"])
def test_small_angle_linearization_is_eq1(name):
    """Without drag the rigid body linearizes, at the route's heading, to eq. (1) (rotated)."""
    s = load_scenario(name)
    frame = route_frame(s)
    q = make_plant("nonlinear", s, frame, drag=0.0)
    lin = make_plant("linear", s, frame)
    A, B = q.linearize()
    Al, Bl = lin.matrices()
    T = np.eye(12)
    T[0:3, 0:3] = frame.axes.T  # route-frame deviation -> world
    T[3:6, 3:6] = frame.axes.T
    np.testing.assert_allclose(A, T @ Al @ T.T, atol=1e-6)
    np.testing.assert_allclose(B, T @ Bl, atol=1e-6)


def test_small_angle_trajectories_agree():
    """A small roll/pitch doublet flown open loop: nonlinear and linear positions agree to
    second order in the amplitude."""
    s = load_scenario("simulation1")
    frame = route_frame(s)
    t = np.linspace(0.0, 4.0, 801)
    devs = []
    for amp in (1e-3, 2e-3):
        def u(tt, amp=amp):
            sgn = 1.0 if tt < 0.2 else (-1.0 if tt < 0.4 else 0.0)
            return np.array([0.3 * amp * sgn, amp * sgn, -0.5 * amp * sgn, 0.0])

        out = []
        for kind in ("linear", "nonlinear"):
            p = make_plant(kind, s, frame, drag=0.0)
            x0 = p.trim_state(np.array([0.0]))[0]
            X = rk4(lambda tt, x, p=p: p.derivative(tt, x, p.trim_input() + u(tt)), t, x0)
            out.append(p.positions(t, X))
        devs.append(np.abs(out[0] - out[1]).max() / np.abs(out[0] - frame.route(t)).max())
    assert devs[0] < 5e-3
    assert 1.9 < devs[1] / devs[0] < 2.1  # relative difference linear in amp: second order


def test_linear_plant_is_the_channel_models():
    from cvxavoid.transcription.model import channel_model

    s = load_scenario("simulation1")
    lin = make_plant("linear", s, route_frame(s))
    A, B = lin.matrices()
    for name, rows, u in (("lateral", [1, 4, 6, 9], 1), ("along_track", [0, 3, 7, 10], 2),
                          ("vertical", [2, 5], 0)):
        m = channel_model(s.vehicle, name, s.input_limits)
        np.testing.assert_allclose(A[np.ix_(rows, rows)], m.A)
        np.testing.assert_allclose(B[rows, u], m.B[:, 0])


# ------------------------------------------------------------------------------ reference
def test_reference_reproduces_the_plan(sim1):
    ref = PlanReference.from_plan(sim1)
    t = np.linspace(0.0, 60.0, 777)
    Z, u = ref.evaluate(t)
    tr = sim1.trajectories[1]
    np.testing.assert_allclose(Z[:, [1, 4, 6, 9]], tr.states_at(t), atol=1e-12)
    np.testing.assert_allclose(u[:, 1], tr.inputs_at(t), atol=1e-12)
    assert np.all(Z[:, [0, 2, 3, 5, 7, 8, 10, 11]] == 0.0)
    np.testing.assert_allclose(sim1.frame.to_world(t, Z[:, :3]), sim1.position_at(t), atol=1e-9)
    # left limits at the breaks: the polynomial of the ending segment
    b = tr.breaks[5]
    Zl, _ = ref.evaluate(np.array([b]), left=True)
    np.testing.assert_allclose(Zl[0, [1, 4, 6, 9]], tr.states_at(np.array([b - 1e-12]))[0],
                               atol=1e-6)


# ------------------------------------------------------------------------------ Fig. 7
def test_fig7_closed_loop_tracks_simulation1(sim1_linear):
    """Linear plant, no disturbance: closed loop within 1e-3 r of the optimal trajectory."""
    r = sim1_linear.scenario.safety_distance
    cl = sim1_linear.fly(closed_loop=True)
    assert cl.max_deviation <= 1e-3 * r
    assert cl.min_separation >= r * (1 - 1e-4)
    assert cl.saturated_fraction == 0.0


def test_fig7_exact_open_loop_does_not_drift_on_the_converged_mesh(sim1_linear):
    """Measured and explained (see cvxavoid.flight.simulation): the input polynomial integrated
    exactly leaves the state polynomial only inside the segments (1.6 mm: within the planner's
    a posteriori mesh tolerance, 1e-4 r) and is back on it at every segment end (Gauss
    quadrature), so the exact open loop does not drift; RK4 at the default step drifts by its
    truncation error only (3.8 mm here: its steps straddle the segment breaks, where the
    input polynomial jumps)."""
    r = sim1_linear.scenario.safety_distance
    exact = sim1_linear.run(1, closed_loop=False, integrator="adaptive", rtol=1e-10,
                            atol=1e-12).flights[0]
    assert 1e-5 * r < exact.max_deviation < 1e-4 * r
    assert exact.deviation[-1] < 1e-2 * exact.max_deviation  # 3e-6 m at t = T (tolerance)
    rk = sim1_linear.fly(closed_loop=False)
    assert exact.max_deviation <= rk.max_deviation < 1e-3 * r
    assert rk.deviation[-1] < 5e-3  # truncation drift of RK4 at dt = 5 ms (3.8 mm; 0.85 mm on
    # the degree-6 mesh before issue 10: more breaks and input jumps inside its steps now)


def test_fig7_open_loop_diverges_with_the_papers_transcription():
    """The paper's Simulation I transcription (one global polynomial, N = 41): the open loop
    leaves the optimal trajectory by 2.1 m, the LQR closed loop by 0.13 m: >= 10x."""
    s = load_scenario("simulation1")
    s = Scenario.from_dict(s.to_dict() | {"discretization": {"mesh": "single", "degree": 41}},
                           name="simulation1_N41")
    res = plan(s)
    assert res.status == "optimal"
    sim = Simulator(res, "linear")
    ol, cl = sim.fly(closed_loop=False), sim.fly(closed_loop=True)
    assert ol.max_deviation > 1.0
    assert ol.max_deviation >= 10.0 * cl.max_deviation
    assert cl.max_deviation < 1e-2 * s.safety_distance


# ------------------------------------------------------------------------------ nonlinear
_ENCOUNTERS = [n for n in bundled_scenarios() if n != "blocked_end"]


@pytest.mark.parametrize("name", _ENCOUNTERS)
def test_nonlinear_closed_loop_keeps_separation(name):
    """Rigid-body quadrotor, plan with |phi|, |theta| <= 0.3 rad, no disturbance: the closed
    loop keeps at least 0.99 r on every bundled encounter."""
    s = flight_scenario(load_scenario(name), "nonlinear")
    assert s.attitude_limit == NONLINEAR_ATTITUDE_LIMIT
    res = plan(s)
    assert res.status == "optimal"
    f = simulate(res, plant="nonlinear", dt=0.02)  # results agree with dt = 5 ms to 1e-4 m
    assert f.min_separation >= 0.99 * s.safety_distance
    assert f.max_attitude < 0.5
    assert f.max_deviation < 0.5


def test_blocked_end_cannot_be_flown():
    res = plan(load_scenario("blocked_end"))
    with pytest.raises(ValueError, match="infeasible"):
        Simulator(res, "linear")


def test_open_loop_nonlinear_diverges(sim1):
    res = plan(flight_scenario(load_scenario("simulation1"), "nonlinear"))
    sim = Simulator(res, "nonlinear", dt=0.02)
    ol = sim.fly(closed_loop=False)
    cl = sim.fly(closed_loop=True)
    assert ol.max_deviation > 20 * cl.max_deviation


# ------------------------------------------------------------------------------ loop details
def test_saturation_in_the_loop(sim1):
    """Large noise: the commanded inputs hit the limits and never exceed them."""
    sim = Simulator(sim1, "linear", dt=0.02)
    f = sim.fly(disturbances=Disturbances(noise=StateSigma.scaled(0.5)), seed=3)
    lo, hi = sim.plant.input_bounds()
    assert f.saturated_fraction > 0.05
    assert np.all(f.inputs >= lo - 1e-12) and np.all(f.inputs <= hi + 1e-12)


def test_infinite_horizon_gain_also_tracks(sim1):
    f = simulate(sim1, plant="linear", gain="infinite", dt=0.01)
    assert f.max_deviation <= 1e-3 * sim1.scenario.safety_distance


def test_initial_offset_is_corrected(sim1):
    off = np.zeros(12)
    off[1] = 0.5  # 0.5 m to the left
    sim = Simulator(sim1, "linear", dt=0.01)
    f = sim.fly(disturbances=Disturbances(initial_offset=tuple(off)))
    assert f.deviation[0] == pytest.approx(0.5)
    assert f.deviation[(f.t > 10.0) & (f.t < 20.0)].max() < 1e-3  # before the maneuver


# ------------------------------------------------------------------------------ disturbances
def test_wind_gusts_are_ornstein_uhlenbeck():
    w = Wind(speed=4.0, direction=90.0, gust_sigma=1.0, gust_time=2.0)
    t = np.linspace(0.0, 4000.0, 200_001)
    v = w.sample(t, np.random.default_rng(1), np.random.default_rng(2))
    np.testing.assert_allclose(v[:, :2].mean(axis=0), [0.0, 4.0], atol=0.15)
    np.testing.assert_allclose(v.std(axis=0), [1.0, 1.0, 0.5], rtol=0.08)
    g = v[:, 0] - v[:, 0].mean()
    lag = int(2.0 / (t[1] - t[0]))  # one correlation time
    rho = float(np.mean(g[:-lag] * g[lag:]) / np.var(g))
    assert rho == pytest.approx(np.exp(-1.0), abs=0.08)


def test_disturbances_reproducible_per_run():
    d = Disturbances(noise=StateSigma.scaled(0.1), wind=Wind(3.0),
                     initial_sigma=StateSigma(position=0.2))
    t = np.linspace(0.0, 10.0, 101)
    a, b, c = d.realize(t, 7, 2), d.realize(t, 7, 2), d.realize(t, 7, 3)
    for x, y in ((a.noise, b.noise), (a.wind, b.wind), (a.initial_offset, b.initial_offset)):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a.noise, c.noise) and not np.allclose(a.wind, c.wind)
    assert d.random and not Disturbances(wind=Wind(2.0, direction=0.0, gust_sigma=0.0)).random
    with pytest.raises(ValueError):
        StateSigma(position=-1.0)
    with pytest.raises(ValueError):
        Wind(speed=-1.0)


def test_flights_reproducible_with_a_seed(sim1):
    sim = Simulator(sim1, "nonlinear", dt=0.05)
    d = Disturbances(noise=StateSigma.scaled(0.05), wind=Wind(3.0))
    batch = sim.run(3, disturbances=d, seed=11, keep=False)
    again = sim.run(3, disturbances=d, seed=11, keep=False)
    alone = sim.run(1, disturbances=d, seed=11, first_run=2, keep=False)
    other = sim.run(1, disturbances=d, seed=12, first_run=2, keep=False)
    np.testing.assert_array_equal(batch.min_separation, again.min_separation)
    assert alone.min_separation[0] == pytest.approx(batch.min_separation[2], rel=1e-12)
    assert other.min_separation[0] != batch.min_separation[2]
    assert isinstance(sim.plant, QuadrotorPlant) and not isinstance(sim.plant, LinearPlant)


@pytest.mark.slow
def test_adaptive_closed_loop_agrees_with_rk4(sim1_linear):
    """solve_ivp (RK45, rtol 1e-8) between breaks vs fixed-step RK4 at 5 ms (~6 s)."""
    a = sim1_linear.fly(closed_loop=True, integrator="adaptive")
    b = sim1_linear.fly(closed_loop=True)
    assert abs(a.max_deviation - b.max_deviation) < 1e-6
    assert abs(a.min_separation - b.min_separation) < 1e-6
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-6)


def test_saturation_of_the_overshooting_input_polynomial():
    """near_head_on with the paper's unbounded attitude. With input limits at the LG points only
    (``inputs: nodes``) the planned input polynomial exceeds the 1.18 N limit between them
    (by 0.39 N on the default degree-7 mesh); without saturation the closed loop tracks it. The
    default (``inputs: bernstein``) keeps the polynomial within the limit at every time, and
    the saturated closed loop tracks; so does a plan with the attitude limit."""
    s = load_scenario("near_head_on")
    r = s.safety_distance
    free = Simulator(plan(s.replace(discretization={"inputs": "nodes"})), "linear", dt=0.01,
                     saturate=False)
    assert free.reference_input_excess > 0.2
    assert free.fly().max_deviation < 1e-3 * r
    dense = Simulator(plan(s), "linear", dt=0.01)
    assert dense.reference_input_excess < 0.02
    f = dense.fly()
    assert f.max_deviation < 1e-3 * r and f.min_separation >= r * (1 - 1e-3)
    bounded = Simulator(plan(s.replace(attitude_limit=0.3)), "linear", dt=0.01)
    assert bounded.reference_input_excess <= 0.0
    f = bounded.fly()
    assert f.max_deviation < 1e-3 * r and f.min_separation >= r * (1 - 1e-4)


def test_fig7_at_a_50_hz_control_rate_open_loop_drifts_closed_loop_tracks(sim1_linear):
    """The paper's Fig. 7 on the default (converged) plan: RK4 at 50 Hz, a typical flight-control
    rate. The open loop accumulates RK4 truncation error in the marginally stable chain of
    integrators (measured 0.21 m); the LQR closed loop stays within 1e-3 r (2.4 mm): >= 10x."""
    r = sim1_linear.scenario.safety_distance
    sim = Simulator(sim1_linear.result, "linear", dt=0.02)
    ol, cl = sim.fly(closed_loop=False), sim.fly(closed_loop=True)
    assert cl.max_deviation <= 1e-3 * r
    assert ol.max_deviation >= 10.0 * cl.max_deviation
    assert cl.min_separation >= r * (1 - 1e-4)
