"""Gaps left by earlier sessions in the continuous-time verification: the branch of
:func:`cvxavoid.verification.polynomial.minimize` that stops at ``MAX_ROUNDS`` or
``MAX_PIECES`` with pieces left uncertified.

The reference is a polynomial with a known minimum: ``P(x) = x^4 - x^2 + x / 5 + 5/4`` on ``x
in [-1, 1]``, in Chebyshev form ``(9/8) T0 + (1/5) T1 + (1/8) T4`` (``x^4 = (3 T0 + 4 T2 + T4) /
8``, ``x^2 = (T0 + T2) / 2``); its minimum from the real roots of ``P'`` (numpy.roots), its
values from the power form."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import cached_plan

from cvxavoid.verification import polynomial
from cvxavoid.verification.polynomial import minimize

A, B = 2.0, 6.0  # the piece [a, b] in time (s)
POWER = np.array([1.25, 0.2, -1.0, 0.0, 1.0])  # increasing powers of x
COEF = np.array([[9 / 8, 1 / 5, 0.0, 0.0, 1 / 8]])
_X = np.roots(np.polynomial.polynomial.polyder(POWER)[::-1])
_X = _X.real[np.abs(_X.imag) < 1e-12]
X_MIN = float(_X[np.argmin(np.polynomial.polynomial.polyval(_X, POWER))])
TRUE_MIN = float(np.polynomial.polynomial.polyval(X_MIN, POWER))
T_MIN = (A + B) / 2 + (B - A) / 2 * X_MIN


def _value(t: np.ndarray) -> np.ndarray:
    """P at times ``t`` from its power form (independent of the Chebyshev coefficients)."""
    x = (2.0 * np.asarray(t, dtype=float) - A - B) / (B - A)
    return np.polynomial.polynomial.polyval(x, POWER)


@pytest.fixture(params=[True, False], ids=["compiled", "numpy"])
def twin(request, monkeypatch):
    """The compiled kernel and its NumPy twin (the kernel takes the limits as arguments)."""
    if request.param and polynomial._kernel() is None:
        pytest.skip("numba is not installed: only the NumPy twin runs")
    monkeypatch.setattr(polynomial, "COMPILED", request.param)
    return request.param


def test_minimize_certifies_and_attains_the_reference_minimum(twin):
    value, where = minimize([(COEF, np.array([A]), np.array([B]))], _value)
    np.testing.assert_allclose(COEF[0], np.polynomial.chebyshev.poly2cheb(POWER), rtol=0, atol=1e-15)
    assert value == pytest.approx(TRUE_MIN, abs=1e-12)
    assert abs(where - T_MIN) < 1e-5 and _value(np.array([where]))[0] == pytest.approx(value, abs=1e-15)
    assert minimize([(COEF, np.array([A]), np.array([B]))], _value, floor=TRUE_MIN - 1e-6) is None


@pytest.mark.parametrize(("limit", "small"), [("MAX_ROUNDS", 0), ("MAX_ROUNDS", 1),
                                              ("MAX_PIECES", 0)])
def test_minimize_stopped_early_is_a_lower_bound_not_a_proof(twin, monkeypatch, limit, small):
    """Stopped at MAX_ROUNDS or MAX_PIECES with pieces left, minimize certifies no floor (it
    does not return None for a floor the polynomial does keep) and reports a value below the
    true minimum (a rigorous lower bound, not attained), at a time inside the piece."""
    monkeypatch.setattr(polynomial, limit, small)
    groups = [(COEF, np.array([A]), np.array([B]))]
    floor = TRUE_MIN - 1e-6  # kept by P: certified with the default limits (test above)
    got = minimize(groups, _value, floor=floor)
    assert got is not None, "stopped early, minimize claimed P >= floor"
    value, where = got
    assert value < floor and value <= TRUE_MIN
    assert A <= where <= B
    value, where = minimize(groups, _value)
    assert value < TRUE_MIN - 1e-9  # a bound, below the minimum: what was established
    assert _value(np.array([where]))[0] > value
    assert A <= where <= B


def test_the_verification_stopped_early_does_not_call_the_plan_safe(monkeypatch):
    """Through verify_plan: the plan of Simulation I keeps r over continuous time with the
    default limits; with MAX_ROUNDS = 0 the separation is only bounded below, and the
    verification does not call the plan safe. On the NumPy path (``COMPILED = False``), which
    reads the limits at every call; the compiled minimize is held to the same above."""
    from cvxavoid.encounter.analysis import analyze
    from cvxavoid.transcription.model import CHANNEL_AXIS, channel_model
    from cvxavoid.verification.verify import verify_plan

    res = cached_plan("simulation1")
    sc = res.scenario
    axis = CHANNEL_AXIS[sc.maneuver]
    model = channel_model(sc.vehicle, sc.maneuver, sc.input_limits)
    tracks = analyze(sc, axis).tracks

    def check():
        return verify_plan({axis: res.trajectories[axis]}, {axis: model}, tracks, sc.safety_distance,
                           sc.horizon)

    monkeypatch.setattr(polynomial, "COMPILED", False)
    full = check()
    assert full.safe and full.min_separation == pytest.approx(res.min_separation, rel=1e-12)
    monkeypatch.setattr(polynomial, "MAX_ROUNDS", 0)
    early = check()
    assert not early.safe and not early.ok
    assert early.min_separation < full.min_separation * (1 - 1e-6)  # a bound below the minimum
    assert any("separation" in p for p in early.problems)
