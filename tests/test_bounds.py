"""Keep-out windows and their linear bounds at sample times.

References are computed here directly from the definition of the keep-out: the own UAV at
deviation ``d`` along the maneuver axis is safe from an intruder at relative position ``q`` when
``|d e_k - q| >= r`` (DESIGN.md, "Shared conventions"; geometry.py module docs).
"""

import numpy as np
import pytest

from cvxavoid.convex.bounds import SampledKeepOuts, side_bounds
from cvxavoid.encounter.geometry import RelativeTrack, keepout

R, T = 25.0, 60.0
TRACKS = [
    RelativeTrack(np.array([-90.0, 3.0, 0.0]), np.array([3.0, 0.1, 0.0])),  # slow overtaking
    RelativeTrack(np.array([300.0, -180.0, 4.0]), np.array([-10.0, 6.0, -0.1])),  # oblique
    RelativeTrack(np.array([120.0, 0.0, -30.0]), np.array([-4.0, 0.0, 1.0])),  # vertical crossing
]


def direct_half_width(track: RelativeTrack, axis: int, t: np.ndarray) -> np.ndarray:
    q = track.at(t)
    others = [i for i in range(3) if i != axis]
    s2 = np.sum(q[:, others] ** 2, axis=1)
    return np.sqrt(np.maximum(R**2 - s2, 0.0))


@pytest.mark.parametrize("track", TRACKS)
@pytest.mark.parametrize("axis", [1, 2])
def test_window_and_half_width_match_the_definition(track, axis):
    ko = keepout(track, 0, axis, R, T)
    t = np.linspace(0.0, T, 6001)
    rho = direct_half_width(track, axis, t)
    if ko is None:
        assert np.all(rho == 0.0)
        return
    np.testing.assert_allclose(ko.half_width(t), rho, atol=1e-9 * R)
    inside = rho > 0
    assert ko.t_in <= t[inside].min() and t[inside].max() <= ko.t_out
    # the window edges are the roots of rho: just inside them rho > 0
    eps = 1e-6 * (ko.t_out - ko.t_in)
    assert np.all(direct_half_width(track, axis, np.array([ko.t_in + eps, ko.t_out - eps])) > 0)


@pytest.mark.parametrize("track", TRACKS[:2])
@pytest.mark.parametrize("sign", [1, -1])
def test_compensated_bounds_keep_the_chord_clear_between_samples(track, sign):
    ko = keepout(track, 0, 1, R, T)
    t = np.linspace(0.0, T, 181)  # coarse: 0.33 s apart, the chord error is large
    lo, hi = side_bounds([ko], {0: sign}, t, free=1e6)
    b = lo if sign > 0 else hi
    # the piecewise-linear interpolant of the bounds clears the exact keep-out everywhere
    fine = np.linspace(0.0, T, 60_001)
    chord = np.interp(fine, t, b)
    true = ko.center(fine) + sign * ko.half_width(fine)
    in_window = (fine >= ko.t_in) & (fine <= ko.t_out)
    assert np.all(sign * (chord - true)[in_window] >= -1e-9 * R)
    # and without compensation it would not (the test can fail)
    lo0, hi0 = side_bounds([ko], {0: sign}, t, free=1e6, compensate=False)
    b0 = np.where(np.abs(lo0 if sign > 0 else hi0) < 1e5, lo0 if sign > 0 else hi0, 0.0)
    assert np.min(sign * (np.interp(fine, t, b0) - true)[in_window]) < -1e-3 * R


def test_unassigned_keepouts_impose_nothing_and_two_sides_combine():
    kos = [keepout(tr, i, 1, R, T) for i, tr in enumerate(TRACKS[:2])]
    t = np.linspace(0.0, T, 601)
    lo, hi = side_bounds(kos, {}, t, free=1e6)
    assert np.all(lo == -1e6) and np.all(hi == 1e6)
    lo, hi = side_bounds(kos, {0: 1, 1: -1}, t, free=1e6)
    lo0, _ = side_bounds(kos[:1], {0: 1}, t, free=1e6)
    _, hi1 = side_bounds(kos[1:], {0: -1}, t, free=1e6)
    np.testing.assert_array_equal(lo, lo0)
    np.testing.assert_array_equal(hi, hi1)


@pytest.mark.parametrize("track", TRACKS[:3])
def test_finer_bounds_relax_both_samplings(track):
    # the bounds that the planner's rows get from a finer sampling (its own times plus a fresh
    # window's angle samples and ends) are no tighter than either sampling's own bound at those
    # times, and looser somewhere (the chord compensation shrinks where intervals are split)
    from cvxavoid.convex.bounds import SampledKeepOuts
    from cvxavoid.transcription.discretization import keepout_samples

    ko = keepout(track, 0, 1, R, T)
    t = np.linspace(0.0, T, 1201)
    extra = keepout_samples([ko])
    u = np.union1d(t, extra)
    for sign in (1, -1):
        own = side_bounds([ko], {0: sign}, t, 1e9)[0 if sign > 0 else 1]
        fine = side_bounds([ko], {0: sign}, u, 1e9)[0 if sign > 0 else 1][np.isin(u, t)]
        relaxed = SampledKeepOuts([ko], t, finer=extra).bounds({0: sign}, 1e9)[0 if sign > 0 else 1]
        assert np.all(sign * relaxed <= sign * own + 1e-12) and np.all(sign * relaxed <= sign * fine + 1e-12)
        assert np.any(sign * relaxed < sign * own - 1e-9)


@pytest.mark.parametrize("track", TRACKS)
@pytest.mark.parametrize("axis", [1, 2])
def test_closed_form_chord_gap_is_the_finely_sampled_maximum(track, axis):
    # KeepOut.chord_gap (the largest rho - chord(rho) per interval, in closed form) against
    # 20 001 points per interval on random intervals, the windows' edges inside some of them:
    # never below the sampled maximum, and above it by no more than the sampling misses
    ko = keepout(track, 0, axis, R, T)
    if ko is None:
        pytest.skip("no window on this axis")
    rng = np.random.default_rng(7)
    span = ko.t_out - ko.t_in
    t = np.sort(rng.uniform(ko.t_in - 0.1 * span, ko.t_out + 0.1 * span, 41))
    gap = ko.chord_gap(t)
    frac = np.linspace(0.0, 1.0, 20_001)
    for j in range(len(t) - 1):
        sub = t[j] + frac * (t[j + 1] - t[j])
        rho = direct_half_width(track, axis, np.r_[t[j], t[j + 1], sub])
        chord = rho[0] + frac * (rho[1] - rho[0])
        inside = (sub >= ko.t_in) & (sub <= ko.t_out)
        sampled = max(float(np.max((rho[2:] - chord)[inside], initial=0.0)), 0.0)
        assert gap[j] >= sampled - 1e-12 * R  # round-off only
        # and the exact maximum is where the sampling finds it (measured: within 6e-9 m)
        assert gap[j] <= sampled + 1e-8 * R
    assert np.any(gap > 1e-3 * R)  # the test can fail: some intervals have a real chord error


@pytest.mark.parametrize("track", TRACKS)
@pytest.mark.parametrize("axis", [1, 2])
def test_compiled_compensation_gives_the_same_numbers(track, axis):
    # the fast path's Numba kernel (bounds._straight_loops) against the NumPy computation, on
    # random sample times around the window (edges inside intervals, a duplicated time)
    from cvxavoid.convex.bounds import _sample, warm_up

    if not warm_up():
        pytest.skip("numba is not installed")
    ko = keepout(track, 0, axis, R, T)
    if ko is None:
        pytest.skip("no window on this axis")
    rng = np.random.default_rng(11)
    span = ko.t_out - ko.t_in
    t = np.sort(np.r_[rng.uniform(ko.t_in - 0.2 * span, ko.t_out + 0.2 * span, 300), ko.t_in + 0.3 * span])
    t = np.sort(np.r_[t, t[150]])
    plain, compiled = _sample(ko, t, True), _sample(ko, t, True, compiled=True)
    assert plain[0] == compiled[0]
    for j in (1, 2, 3):  # centre, compensated and exact half-width
        np.testing.assert_array_equal(compiled[j], plain[j])
    assert np.any(plain[2] > ko.half_width(t[plain[0]]) + 1e-3)  # a real compensation somewhere


@pytest.mark.parametrize("finer", [False, True])
def test_compiled_bounds_update_gives_the_same_numbers(finer):
    # the fast path's update kernel (bounds._bound_loops) against np.maximum / np.minimum, for
    # one and two keep-outs per side, both signs, scaled, on the own and on a finer sampling
    from cvxavoid.convex.bounds import warm_up
    from cvxavoid.transcription.discretization import keepout_samples

    if not warm_up():
        pytest.skip("numba is not installed")
    kos = [keepout(tr, i, 1, R, T) for i, tr in enumerate(TRACKS[:2])]
    t = np.linspace(0.0, T, 1201)
    extra = keepout_samples(kos) if finer else None
    for assignment in ({0: 1}, {1: -1}, {0: 1, 1: 1}, {0: -1, 1: -1}, {0: 1, 1: -1}, {}):
        plain = SampledKeepOuts(kos, t, finer=extra).bounds(assignment, 1e6, 7.5)
        fast = SampledKeepOuts(kos, t, finer=extra, compiled=True).bounds(assignment, 1e6, 7.5,
                                                                         read_only=True)
        for p, f in zip(plain, fast, strict=True):
            np.testing.assert_array_equal(f, p)
            assert p.flags.writeable and not f.flags.writeable  # read_only: shared rows stay intact
        assert np.any(plain[0] > -1e6 / 7.5) == any(s > 0 for s in assignment.values())  # can fail


@pytest.mark.parametrize("call, match", [
    (lambda s: SampledKeepOuts(s.keepouts, s.t, False, finer=np.array([1.0])), "finer: needs compensate"),
    (lambda s: s.excess(0, np.ones(len(s.t))), "excess: needs compensate"),
])
def test_finer_sampling_and_excess_need_the_compensation(call, match):
    ko = keepout(TRACKS[0], 0, 1, R, T)
    plain = SampledKeepOuts([ko], np.linspace(0.0, T, 61), compensate=False)
    with pytest.raises(ValueError, match=match):
        call(plain)


def test_excess_is_the_weighted_compensation_and_inf_beside_the_window():
    # against the definition: sum_j w_j (half_j - rho_j) over the rows the keep-out bounds,
    # with half - c the bounds' own half-width there; a weight beside the window gives inf
    ko = keepout(TRACKS[0], 0, 1, R, T)
    t = np.linspace(0.0, T, 241)
    sk = SampledKeepOuts([ko], t)
    lo, _ = sk.bounds({0: 1}, 1e9)
    rows = np.flatnonzero(lo > -1e9)
    inside = (t[rows] >= ko.t_in) & (t[rows] <= ko.t_out)
    assert not inside[0] and not inside[-1] and inside[1:-1].all()  # a row beside each end
    w = np.zeros(len(t))
    w[rows[1:-1]] = np.linspace(1.0, 2.0, len(rows) - 2)
    ref = float(np.sum(w[rows] * (lo[rows] - ko.center(t[rows]) - ko.half_width(t[rows]))))
    assert ref > 0.0 and sk.excess(0, w) == pytest.approx(ref, rel=1e-12)
    w[rows[0]] = 1e-3
    assert sk.excess(0, w) == np.inf
