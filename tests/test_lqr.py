"""Tests of the LQR gains (cvxavoid.flight.lqr) and the default tracking design."""

from __future__ import annotations

import control
import numpy as np
import pytest

from cvxavoid.encounter.geometry import route_frame
from cvxavoid.flight.lqr import finite_horizon_lqr, infinite_horizon_lqr, riccati_rhs
from cvxavoid.flight.plants import make_plant
from cvxavoid.flight.simulation import DEFAULT_DT, TrackingController, default_weights
from cvxavoid.scenario import InputLimits, Vehicle, load_scenario
from cvxavoid.transcription.model import channel_model


def _lateral():
    v = Vehicle()
    m = channel_model(v, "lateral", InputLimits.default(v))
    Q = np.diag([16.0, 1.0, 100.0, 0.25])
    R = np.array([[0.72]])
    return m.A, m.B, Q, R


def test_long_horizon_riccati_matches_control_lqr():
    """Far from t_f, P(t) of (14) is the stabilizing ARE solution (python-control's lqr)."""
    A, B, Q, R = _lateral()
    K_ref, P_ref, _ = control.lqr(A, B, Q, R)
    gain = finite_horizon_lqr(A, B, Q, R, np.zeros_like(Q), 0.0, 60.0)
    np.testing.assert_allclose(gain.P(0.0), P_ref, rtol=1e-6, atol=1e-8 * np.abs(P_ref).max())
    np.testing.assert_allclose(gain.K(0.0), K_ref, rtol=1e-6, atol=1e-8 * np.abs(K_ref).max())
    np.testing.assert_allclose(gain.K(30.0), K_ref, rtol=1e-6, atol=1e-8 * np.abs(K_ref).max())
    # and it is a steady state of (14)
    assert np.abs(riccati_rhs(P_ref, A, B, Q, np.linalg.inv(R))).max() < 1e-8 * np.abs(P_ref).max()


def test_terminal_condition_and_symmetry():
    A, B, Q, R = _lateral()
    S = np.diag([3.0, 2.0, 1.0, 0.5])
    gain = finite_horizon_lqr(A, B, Q, R, S, 0.0, 5.0)
    np.testing.assert_allclose(gain.P(5.0), S, atol=1e-12)
    P = gain.P(np.linspace(0.0, 5.0, 11))
    assert P.shape == (11, 4, 4)
    np.testing.assert_allclose(P, P.transpose(0, 2, 1), atol=0)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    # K = R^-1 B' P
    np.testing.assert_allclose(gain.K(1.0), np.linalg.solve(R, B.T @ gain.P(1.0)), rtol=1e-12)


def test_scalar_riccati_against_the_closed_form():
    """x' = u, q = r = 1, S = 0: -p' = 1 - p^2, p(T) = 0  =>  p(t) = tanh(T - t)."""
    T = 3.0
    gain = finite_horizon_lqr(np.zeros((1, 1)), np.ones((1, 1)), np.eye(1), np.eye(1),
                              np.zeros((1, 1)), 0.0, T)
    t = np.linspace(0.0, T, 31)
    np.testing.assert_allclose(gain.P(t)[:, 0, 0], np.tanh(T - t), atol=1e-8)


def test_time_varying_matrices_are_accepted():
    A, B, Q, R = _lateral()
    const = finite_horizon_lqr(A, B, Q, R, None, 0.0, 4.0)
    tv = finite_horizon_lqr(lambda t: A, lambda t: B, Q, R, None, 0.0, 4.0)
    np.testing.assert_allclose(tv.K(np.array([0.0, 2.0, 4.0])), const.K(np.array([0.0, 2.0, 4.0])),
                               rtol=1e-7, atol=1e-9)


def test_infinite_horizon_gain_is_control_lqr():
    A, B, Q, R = _lateral()
    K_ref, P_ref, _ = control.lqr(A, B, Q, R)
    gain = infinite_horizon_lqr(A, B, Q, R)
    assert gain.kind == "infinite"
    np.testing.assert_allclose(gain.K(12.3), K_ref, rtol=1e-12)
    np.testing.assert_allclose(gain.K(np.array([0.0, 1.0]))[1], K_ref, rtol=1e-12)


@pytest.mark.parametrize("bad", ["A", "Q", "R", "Rdef", "tf"])
def test_bad_arguments(bad):
    A, B, Q, R = _lateral()
    kw = {"A": A, "B": B, "Q": Q, "R": R, "S": None, "t0": 0.0, "tf": 1.0}
    kw |= {"A": np.zeros((3, 3))} if bad == "A" else {}
    kw |= {"Q": np.eye(3)} if bad == "Q" else {}
    kw |= {"R": np.eye(2)} if bad == "R" else {}
    kw |= {"R": -np.eye(1)} if bad == "Rdef" else {}
    kw |= {"tf": 0.0} if bad == "tf" else {}
    with pytest.raises(ValueError):
        finite_horizon_lqr(**kw)


@pytest.mark.parametrize("kind", ["linear", "nonlinear"])
def test_default_design_is_stable_and_rk4_friendly(kind):
    """The default weights stabilize the linearization with poles RK4 resolves at DEFAULT_DT."""
    s = load_scenario("simulation1")
    plant = make_plant(kind, s, route_frame(s))
    ctl = TrackingController.design(plant, s.horizon, weights=default_weights(plant))
    A, B = plant.linearize()
    ev = np.linalg.eigvals(A - B @ ctl.gain.K(0.0))
    assert ev.real.max() < -1.0
    assert np.abs(ev).max() * DEFAULT_DT < 0.5  # RK4's stability limit is 2.78
