"""The fast path (cvxavoid.convex.fastpath) gives the plain CVXPY path's results."""

import numpy as np
import pytest
import scipy.sparse as sp

from cvxavoid.bench import perturbed_encounters
from cvxavoid.convex import fastpath
from cvxavoid.convex.fastpath import CondensedQP, FastQP, canonical_data, numba_available
from cvxavoid.convex.planner import Planner
from cvxavoid.encounter.analysis import analyze
from cvxavoid.scenario import load_scenario
from cvxavoid.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR


@pytest.fixture(scope="module")
def sim1():
    sc = load_scenario("simulation1")
    planner = Planner(sc)
    encs = [sc] + perturbed_encounters(sc, 4, seed=3, planner=planner)
    return sc, planner, encs


def _bounds(planner, enc, sign):
    return planner._bounds(analyze(enc, planner.axis), {0: sign})


def test_canonical_data_reproduces_cvxpy(sim1):
    _, planner, encs = sim1
    qp = planner.qp
    lo, hi = _bounds(planner, encs[1], -1)
    qp.lo.value, qp.hi.value = lo, hi
    data = canonical_data(qp.problem, [qp.lo, qp.hi], qp.z)
    ref = qp.problem.get_problem_data("CLARABEL")[0]
    assert np.array_equal(data.b([lo, hi]), ref["b"])
    assert abs(data.P - data.P.T).max() == 0
    assert data.var_offset == 0 and data.var_size == planner.transcription.n_vars


@pytest.mark.parametrize("compiled", [True, False])
def test_active_set_equals_plain_qp(sim1, compiled):
    if compiled and not numba_available():
        pytest.skip("Numba is not installed")
    _, planner, encs = sim1
    fast = FastQP(planner.qp)
    fast.engine.compiled = compiled
    if not compiled:
        fast._keepout = None  # b and the side pattern the NumPy way too
    for enc in encs:
        for sign in (1, -1):
            lo, hi = _bounds(planner, enc, sign)
            a, b = planner.qp.solve(lo, hi), fast.solve(lo, hi)
            assert a.status == b.status == OPTIMAL
            assert b.objective == pytest.approx(a.objective, rel=1e-7)
            assert np.abs(a.z - b.z).max() < 1e-4 * max(1.0, np.abs(a.z).max())
            # CVXPY's sign convention for the equality duals (costates); they are not unique
            # where more bounds are active than there are free variables: many nearly dependent
            # active sample rows (the expensive side), and on a saturated segment all the
            # Bernstein rows of the input polynomial (more rows than its LG values)
            # (a vertex of the multiplier set: up to 6 % of the largest here with the cushioned
            # chord compensation, 14 % with the exact one, which moves the bounds slightly)
            scale = np.abs(a.eq_duals).max()
            assert np.abs(a.eq_duals - b.eq_duals).max() < 2e-1 * scale
    # every solve is certified by the active set itself (no fallback to the plain path), also
    # the expensive side, whose saturated segments make many Bernstein input rows dependent
    assert fast.stats.fallbacks == 0, fast.stats.fallback_reasons
    assert fast.stats.warm_starts >= 2 * len(encs) - 2


def test_planner_with_fast_path_equals_plain(sim1):
    sc, planner, encs = sim1
    fast = Planner(sc, fast=True)  # the one documented way (README's Python API)
    assert isinstance(fast.qp, FastQP) and fast.qp.method == "active_set"
    for enc in encs:
        a, b = planner.solve(enc), fast.solve(enc)
        assert a.ok and b.ok
        assert b.cost == pytest.approx(a.cost, rel=1e-7)
        assert b.side == a.side
        assert b.certificate["certified"] and b.certificate["qp_solves"] == a.certificate["qp_solves"]
        assert b.min_separation == pytest.approx(a.min_separation, abs=1e-6 * sc.safety_distance)
    assert isinstance(fast.qp, FastQP) and fast.qp.stats.fallbacks == 0
    fast._build_qp()  # what a refinement of the sample times does: the fast path stays on
    assert isinstance(fast.qp, FastQP) and fast.qp.method == "active_set"


def test_fast_option_selects_the_backend_and_there_is_no_patching(sim1):
    sc, planner, encs = sim1
    fast = Planner(sc, fast="clarabel")
    assert isinstance(fast.qp, FastQP) and fast.qp.method == "clarabel"
    a, b = planner.solve(encs[1]), fast.solve(encs[1])
    assert b.status == a.status == OPTIMAL and b.side == a.side
    assert b.cost == pytest.approx(a.cost, rel=1e-6)
    # no second way that patches the planner's private methods
    assert not hasattr(fastpath, "enable_fast_path")
    assert "_build_qp" not in vars(fast)


def test_vertical_encounter_equals_plain():
    sc = load_scenario("vertical_crossing")
    plain, fast = Planner(sc), Planner(sc, fast=True)
    for enc in [sc] + perturbed_encounters(sc, 2, seed=1, planner=plain):
        a, b = plain.solve(enc), fast.solve(enc)
        assert b.status == a.status == OPTIMAL
        assert b.cost == pytest.approx(a.cost, rel=1e-6)
        assert b.side == a.side


def test_infeasible_side_falls_back_to_plain(sim1):
    _, planner, encs = sim1
    lo, hi = _bounds(planner, encs[0], 1)
    k = int(np.argmax(lo))
    lo[k], hi[k] = 0.5, 0.4  # an empty interval at one sample
    fast = FastQP(planner.qp)
    a, b = planner.qp.solve(lo, hi), fast.solve(lo, hi)
    assert a.status == b.status == INFEASIBLE
    assert fast.stats.fallbacks == 1
    strict = FastQP(planner.qp, fallback=False)
    assert strict.solve(lo, hi).status == SOLVER_ERROR


def test_solver_api_backends_equal_plain(sim1):
    _, planner, encs = sim1
    lo, hi = _bounds(planner, encs[1], -1)
    a = planner.qp.solve(lo, hi)
    c = FastQP(planner.qp, "clarabel").solve(lo, hi)
    assert c.status == OPTIMAL and c.objective == pytest.approx(a.objective, rel=1e-7)
    o = FastQP(planner.qp, "osqp").solve(lo, hi)
    assert o.status == OPTIMAL and o.objective == pytest.approx(a.objective, rel=1e-4)
    # OSQP's polished multipliers: what a common shift of the bound rows costs, to its tolerance
    for mu_o, mu_a in zip(o.bound_duals, a.bound_duals, strict=True):
        assert mu_o.min() >= 0 and mu_o.sum() == pytest.approx(mu_a.sum(), rel=1e-4, abs=1e-6)


def test_condensed_qp_on_a_generic_problem():
    """Random strictly convex QP with equalities, two-sided and duplicate rows, against CVXPY."""
    import cvxpy as cp

    rng = np.random.default_rng(0)
    n, me, mi = 30, 5, 40
    L = rng.normal(size=(n, n))
    P = L @ L.T / n + 0.1 * np.eye(n)
    c = rng.normal(size=n)
    A_z = rng.normal(size=(me, n))
    b_z = rng.normal(size=me)
    F = rng.normal(size=(mi, n))
    A_n = np.vstack([F, -F, F[:5]])  # two-sided rows and duplicates
    hi = rng.uniform(0.0, 1.0, mi)
    lo = -rng.uniform(0.0, 1.0, mi)
    b_n = np.concatenate([hi, -lo, hi[:5] + 0.05 * rng.uniform(-1, 1, 5)])
    x = cp.Variable(n)
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, P) + c @ x), [A_z @ x == b_z, A_n @ x <= b_n])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    qp = CondensedQP(sp.csr_matrix(P), c, sp.csr_matrix(A_z), b_z, sp.csr_matrix(A_n))
    assert qp.m == mi  # the two-sided and duplicate rows are merged
    cold = qp.solve(b_n)
    warm = qp.solve(b_n, warm=cold.active)
    for res in (cold, warm):
        assert res.status == OPTIMAL
        obj = 0.5 * res.x @ P @ res.x + c @ res.x
        assert obj == pytest.approx(prob.value, rel=1e-8, abs=1e-9)
        assert np.abs(res.x - x.value).max() < 1e-5
    # warm start from the optimal active set: nothing to change
    assert cold.iterations > 0 and warm.iterations == 0


def test_condensed_qp_with_many_dependent_rows():
    """Blocks of 25 rows spanning 7 dimensions each (the Bernstein rows of a degree-6 input on 4
    pieces), saturated by a pull far outside the box: most active candidates are dependent."""
    import cvxpy as cp

    rng = np.random.default_rng(1)
    blocks, d, rows = 4, 7, 25
    n = blocks * d
    L = rng.normal(size=(n, n))
    P = 0.1 * L @ L.T / n + np.eye(n)  # diagonally dominant: a pull on every value saturates it
    target = np.r_[np.zeros(d), np.full(n - d, 5.0)]
    c = -P @ target  # optimum without bounds far outside the box on blocks 2-4
    C = np.vstack([np.eye(d), rng.uniform(0.0, 1.0, size=(rows - d, d))])
    C /= C.sum(axis=1, keepdims=True)  # convex combinations of the values, like Bernstein rows
    A = sp.block_diag([C] * blocks, format="csr")
    A_n = sp.vstack([A, -A], format="csr")
    b_n = np.ones(2 * A.shape[0])
    A_z = sp.csr_matrix(np.r_[np.ones(d), np.zeros(n - d)][None, :])
    x = cp.Variable(n)
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, P) + c @ x), [A_z @ x == 0.5, A_n @ x <= b_n])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    qp = CondensedQP(sp.csr_matrix(P), c, A_z, np.array([0.5]), A_n)
    res = qp.solve(b_n)
    assert res.status == OPTIMAL, res.residuals
    assert len(res.active[0]) <= n  # independent rows only
    assert int((np.abs(A @ x.value) > 1 - 1e-6).sum()) > n  # more rows at their bound than that
    obj = 0.5 * res.x @ P @ res.x + c @ res.x
    assert obj == pytest.approx(prob.value, rel=1e-8)
    warm = qp.solve(b_n * 0.9, warm=res.active)
    assert warm.status == OPTIMAL and np.max(A_n @ warm.x - 0.9 * b_n) <= 1e-8


def test_certificate_rejects_a_wrong_point(sim1):
    """The KKT check is independent of the active-set bookkeeping: the right active set with
    wrong multipliers, or a wrong active set, is not certified."""
    _, planner, encs = sim1
    lo, hi = _bounds(planner, encs[0], -1)
    fq = FastQP(planner.qp)
    eng = fq.engine
    b_n = fq.data.b([lo, hi])[fq.data.n_zero :]
    first = eng.solve(b_n)
    rows, signs = first.active
    assert first.status == OPTIMAL and rows.size >= 2 and not eng._dup
    lam_a = first.lam[np.where(signs > 0, eng._orig_up[rows], eng._orig_dn[rows])]  # active order
    good = eng._finish(rows, signs, lam_a, b_n, 0, fastpath.FEAS_TOL)
    assert good.status == OPTIMAL and good.residuals["gap"] <= fastpath.GAP_RTOL
    assert np.array_equal(good.x, first.x)
    for bad in (1.3 * lam_a, 0.7 * lam_a):  # the point moves off the bounds: gap or infeasible
        res = eng._finish(rows, signs, bad, b_n, 0, fastpath.FEAS_TOL)
        assert res.status == "not_certified"
        assert res.residuals["gap"] > fastpath.GAP_RTOL or res.residuals["primal"] > 1e-8
    # the row with the largest multiplier left out: the bound it held is violated
    keep = np.arange(rows.size) != int(np.argmax(lam_a))
    res = eng._finish(rows[keep], signs[keep], lam_a[keep], b_n, 0, fastpath.FEAS_TOL)
    assert res.status == "not_certified" and res.residuals["primal"] > 1e-6


def test_a_copy_with_more_samples_shares_the_factorization(sim1):
    """A planner's copy with extra keep-out samples (what a re-solve that re-samples builds)
    reuses the factorization and the reduced inverse Hessian's columns of its transcription."""
    sc, planner, encs = sim1
    fast = Planner(sc, fast=True)
    ko = analyze(encs[1], fast.axis).keepouts[0]
    extra = np.linspace(ko.t_in, ko.t_out, 7)[1:-1] + 1e-3
    copy = fast._with(fast.disc.with_samples(extra))
    shared = copy.qp.engine
    assert shared.inverse is fast.qp.engine.inverse and shared.m > fast.qp.engine.m
    own = CondensedQP(shared.P, shared.c, shared.A_z, shared.b_z, shared.A_n)  # a factorization of its own
    assert own.inverse is not shared.inverse
    assert np.abs(own.S - shared.S).max() <= 1e-12 * np.abs(own.S).max()
    lo, hi = copy._bounds(analyze(encs[1], copy.axis), {0: -1})
    a, b = copy.qp.plain.solve(lo, hi), copy.qp.solve(lo, hi)
    assert a.status == b.status == OPTIMAL and copy.qp.stats.fallbacks == 0
    assert b.objective == pytest.approx(a.objective, rel=1e-7)


# ---------------------------------------------------------------------------------- keep-out duals
def _both_sides(planner, enc):
    """The bounds of every intruder on its upper side, then every one on its lower side."""
    info = analyze(enc, planner.axis)
    return [planner._bounds(info, dict.fromkeys(range(len(info.keepouts)), s)) for s in (1, -1)]


@pytest.fixture(scope="module")
def two():
    sc = load_scenario("two_intruders")
    planner = Planner(sc)
    return sc, planner, [sc] + perturbed_encounters(sc, 1, seed=3, planner=planner)


@pytest.mark.parametrize("case", ["sim1", "two"])
def test_bound_duals_equal_the_plain_paths(case, request):
    """The keep-out multipliers mapped from the cone program's (active set and Clarabel's API)
    against CVXPY's ``dual_value`` of the plain path. Clarabel's are the same interior-point
    multipliers (equal to 1e-5 of the largest); the active set's are a vertex of the multiplier
    set where many nearly dependent sample rows are active (fewer nonzeros), so they agree in
    what the rows' common shift costs (their sums) and are nonzero only on rows at their bound."""
    _, planner, encs = request.getfixturevalue(case)
    E = planner.qp._sample_rows
    fast, api = FastQP(planner.qp), FastQP(planner.qp, "clarabel")
    for enc in encs[:3]:
        for lo, hi in _both_sides(planner, enc):
            a, b, c = planner.qp.solve(lo, hi), fast.solve(lo, hi), api.solve(lo, hi)
            assert a.status == b.status == c.status == OPTIMAL
            scale = max(float(np.max(d)) for d in a.bound_duals)
            assert scale > 0.1  # some keep-out bound binds
            d = E @ b.z
            for i, (bound, gap) in enumerate(((lo, d - lo), (hi, hi - d))):
                mu_a, mu_b, mu_c = a.bound_duals[i], b.bound_duals[i], c.bound_duals[i]
                assert mu_b.shape == mu_c.shape == bound.shape
                assert mu_b.min() >= 0 and mu_c.min() >= 0
                assert np.abs(mu_c - mu_a).max() <= 1e-5 * scale
                assert mu_b.sum() == pytest.approx(mu_a.sum(), rel=1e-6, abs=1e-9 * scale)
                # complementary slackness, to the certificate's duality gap (scaled units: r)
                assert np.all(gap[mu_b > 1e-9 * scale] <= 1e-6)
                assert abs(mu_b @ gap) <= fastpath.GAP_RTOL * max(1.0, b.objective)
    assert fast.stats.fallbacks == 0


def test_bound_duals_bound_the_cost_of_relaxed_bounds(sim1):
    """Weak duality with the fast path's multipliers: for bounds moved by ``delta``, the new
    optimum (solved by the plain path) is at least the cost minus ``mu_lo . dlo`` plus
    ``mu_hi . dhi``; relaxing the bound rows costs at most that, tightening at least."""
    _, planner, encs = sim1
    fast = FastQP(planner.qp)
    rng = np.random.default_rng(7)
    E = planner.qp._sample_rows
    checked = 0
    for enc in encs[:2]:
        for lo, hi in _both_sides(planner, enc):
            sol = fast.solve(lo, hi)
            mu_lo, mu_hi = sol.bound_duals
            d = E @ sol.z
            bound_rows = (mu_lo > 0) | (mu_hi > 0) | (d - lo < 1e-3) | (hi - d < 1e-3)
            for step in (-2e-3, 1e-3, 4e-3):  # tighten, then relax, by random amounts
                move = step * rng.uniform(0.0, 1.0, lo.size) * bound_rows
                lo_n = np.where(lo > -fastpath.UNBOUNDED / 2, lo - move, lo)
                hi_n = np.where(hi < fastpath.UNBOUNDED / 2, hi + move, hi)
                predicted = sol.objective - mu_lo @ (lo - lo_n) - mu_hi @ (hi_n - hi)
                new = planner.qp.solve(lo_n, hi_n)
                assert new.status == OPTIMAL
                assert new.objective >= predicted - 1e-8 * sol.objective
                assert new.objective != pytest.approx(sol.objective, rel=1e-6)  # the bounds bind
                checked += 1
    assert checked == 12


@pytest.mark.parametrize("fallback", [True, False])
def test_no_bound_duals_from_an_uncertified_answer(sim1, monkeypatch, fallback):
    """An answer the KKT certificate rejects gives no multipliers of its own: the plain path's
    answer (with CVXPY's duals) with the fallback, none without it."""
    _, planner, encs = sim1
    lo, hi = _bounds(planner, encs[1], -1)
    fast = FastQP(planner.qp, fallback=fallback)
    monkeypatch.setattr(fastpath, "STAT_TOL", -1.0)  # no point passes the certificate
    sol = fast.solve(lo, hi)
    assert fast.stats.fallback_reasons == ["not_certified"]
    if fallback:
        ref = planner.qp.solve(lo, hi)
        assert sol.status == OPTIMAL and fast.stats.last_method == "plain"
        # the same CVXPY problem solved again: equal up to the re-solve's round-off (1.5e-11 of
        # 0.19 seen after other tests had solved it), not bit for bit
        assert all(np.allclose(x, y, rtol=1e-9, atol=1e-9 * max(1.0, float(np.max(y))))
                   for x, y in zip(sol.bound_duals, ref.bound_duals, strict=True))
    else:
        assert sol.status == SOLVER_ERROR and sol.bound_duals is None


def test_fast_planner_solves_one_qp_per_call_with_the_same_result(sim1, monkeypatch):
    """With the active set's multipliers the resolve check's weak-duality shortcut applies: on
    these encounters no relaxation QP is solved (one QP per call: the search's), and the result
    is the one a planner without the multipliers gets from its relaxation QP (the nominal
    encounter needs none: its windows are the planner's own)."""
    sc, _, encs = sim1
    fast = Planner(sc, fast=True)
    results, counts = [], []
    for enc in encs:
        before = fast.qp.stats.solves
        results.append(fast.solve(enc))
        counts.append(fast.qp.stats.solves - before)
    assert counts.count(1) >= len(encs) - 1, counts
    monkeypatch.setattr(FastQP, "_bound_duals", lambda self, lam: None)
    blind = Planner(sc, fast=True)
    for i, (enc, res) in enumerate(zip(encs, results, strict=True)):
        before = blind.qp.stats.solves
        ref = blind.solve(enc)
        # a perturbed encounter's windows are not the planner's: a relaxation QP
        assert blind.qp.stats.solves - before == (2 if i else 1)
        assert ref.ok and res.ok and res.side == ref.side
        assert res.cost == pytest.approx(ref.cost, rel=1e-9)
        # two certified points (different warm starts) agree on the sample rows to the
        # certificate's primal tolerance, in safety distances
        tol = fastpath.PRIMAL_FACTOR * fastpath.FEAS_TOL * sc.safety_distance
        assert np.abs(res.min_separation - ref.min_separation) <= tol


def test_warm_start_takes_fewer_iterations_than_a_cold_start(sim1):
    """Counted, not timed: on a perturbed Simulation I encounter (its keep-out window shifted in
    time), the warm start from the previous encounter's active set (by row index) reaches the
    same certified optimum as a cold start in fewer active-set iterations, scanning few rows."""
    _, planner, encs = sim1
    engine = FastQP(planner.qp).engine
    data = canonical_data(planner.qp.problem, [planner.qp.lo, planner.qp.hi], planner.qp.z)
    b = [data.b(list(_bounds(planner, enc, -1)))[data.n_zero:] for enc in encs[:3]]
    previous = engine.solve(b[1])
    cold, warm = engine.solve(b[2]), engine.solve(b[2], warm=previous.active)
    assert previous.status == cold.status == warm.status == OPTIMAL
    objective = [0.5 * r.x @ (engine.P @ r.x) + engine.c @ r.x for r in (cold, warm)]
    assert objective[1] == pytest.approx(objective[0], rel=1e-9)
    assert 0 < warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
    # the iterations ran on candidate rows only: the warm start's and those that entered are a
    # small part of the rows, and among them every row active at the answer
    assert 0 < len(warm.candidates) < 0.25 * engine.m
    assert set(warm.active[0].tolist()) <= set(warm.candidates.tolist())
    # given the candidates of the warm start's solve, the same optimum
    seeded = engine.solve(b[2], warm=previous.active, candidates=previous.candidates)
    assert seeded.status == OPTIMAL
    assert 0.5 * seeded.x @ (engine.P @ seeded.x) == pytest.approx(objective[0], rel=1e-9)


def test_a_resolve_does_not_depend_on_the_encounters_solved_before(sim1):
    """Passes are independent: encounter A re-solved after B, on a fast planner that solved its
    own encounter first, is bit for bit A re-solved alone on a fresh one, in the same number of
    active-set iterations (a side pattern's warm start and candidate rows are its first solve's,
    and a solve keeps nothing else), also when A is solved a second time."""
    sc, _, encs = sim1
    a, b = encs[1], encs[2]
    alone, after = Planner(sc, fast=True), Planner(sc, fast=True)
    for planner in (alone, after):
        planner.solve()
    after.solve(b)
    runs = []
    for planner in (alone, after, after):
        before = planner.qp.stats.iterations
        runs.append((planner.solve(a), planner.qp.stats.iterations - before))
    (ref, its), *others = runs
    assert ref.ok and its > 0
    for res, n in others:
        assert n == its
        assert res.cost == ref.cost and res.side == ref.side
        assert res.min_separation == ref.min_separation
        np.testing.assert_array_equal(res.position, ref.position)
        np.testing.assert_array_equal(res.control, ref.control)


def _cone_data(B):
    """A CanonicalData around the parameter map ``B`` (two parameters of 3 entries each)."""
    B = sp.csr_matrix(B)
    n = 2
    return fastpath.CanonicalData(
        P=sp.eye(n, format="csc"), P_triu=sp.eye(n, format="csc"), c=np.zeros(n),
        A=sp.csc_matrix((B.shape[0], n)), n_zero=0, B=B, param_slices=[slice(0, 3), slice(3, 6)],
        var_offset=0, var_size=n, offset=0.0)


_B_CVXPY = np.block([[np.zeros((2, 6)), np.array([[1.5], [0.0]])],  # constant rows first
                     [np.hstack([-np.eye(3), np.zeros((3, 3))]), np.array([[0.2], [0.0], [-3.0]])],
                     [np.hstack([np.zeros((3, 3)), np.eye(3)]), np.array([[0.0], [7.0], [0.1]])]])
_B_SCATTERED = _B_CVXPY[[2, 0, 6, 4, 1, 7, 3, 5]] * np.array([[2.0], [1], [-0.5], [3], [1], [1], [1], [1]])
_B_SHARED = _B_CVXPY.copy()
_B_SHARED[3, 4] = 0.25  # row 3 holds entries of p_0 and p_1


@pytest.mark.parametrize(("B", "path"), [(_B_CVXPY, "blocks"), (_B_SCATTERED, "scattered"),
                                         (_B_SHARED, "general")])
def test_b_equals_the_parameter_map_bit_for_bit(B, path):
    """``CanonicalData.b`` (also written into an earlier answer) against ``B @ [p; 1]``, on each
    of its three ways: CVXPY's blocks (slices, +-1), rows of one parameter entry anywhere with
    any coefficient, and rows holding several entries (the sparse product itself)."""
    data = _cone_data(B)
    select = data._select
    kind = "general" if select is None else "blocks" if all(part[3] for part in select[1]) else "scattered"
    assert kind == path
    rng = np.random.default_rng(5)
    out = None
    for _ in range(3):
        p = rng.normal(size=6) * 10.0 ** rng.integers(-8, 9, 6)
        ref = sp.csr_matrix(B) @ np.r_[p, 1.0]
        assert np.array_equal(data.b([p[:3], p[3:]]), ref)
        out = data.b([p[:3], p[3:]], out)  # the previous answer's rows all rewritten
        assert np.array_equal(out, ref)


def test_bound_duals_and_objective_equal_the_direct_formulas(sim1):
    """The keep-out multipliers (from one span of rows, and by block) against the transposed
    parameter map ``max(sign B_n[:, p]' lam, 0)`` (bit for bit, on random multipliers with zeros
    and negative entries), and the certificate's objective against ``1/2 z' P z`` (to round-off: the same
    product, but a dot product may sum in another order)."""
    _, planner, encs = sim1
    fast = FastQP(planner.qp)
    data = fast.data
    B_n = data.B[data.n_zero :]
    rng = np.random.default_rng(11)
    assert fast._dual_span is not None  # CVXPY's blocks: one span; then the per-block way
    for span in (fast._dual_span, None):
        fast._dual_span = span
        for _ in range(3):
            lam = rng.normal(size=B_n.shape[0]) * (rng.uniform(size=B_n.shape[0]) < 0.3)
            got = fast._bound_duals(lam)
            for sign, sl, mu in zip((-1.0, 1.0), data.param_slices, got, strict=True):
                assert np.array_equal(mu, np.maximum(sp.csr_matrix(sign * B_n[:, sl].T) @ lam, 0.0))
    assert fast._engine_objective
    for enc in encs[:2]:
        sol = fast.solve(*_bounds(planner, enc, 1))
        assert sol.status == OPTIMAL
        assert sol.objective == pytest.approx(0.5 * sol.z @ (planner.qp.P @ sol.z), rel=1e-14)


def test_keepout_kernel_equals_its_numpy_twin(sim1):
    """FastQP's compiled update of b and side pattern (``_keepout_b``) against the NumPy way
    (``CanonicalData.b`` and ``FastQP._key``), bit for bit: on the planner's own bounds of both
    sides, on random bounds, with no row bounded and with a NaN (the pattern is then False, as
    ``max`` / ``min``'s NaN compares)."""
    if not numba_available():
        pytest.skip("Numba is not installed")
    _, planner, encs = sim1
    fast = FastQP(planner.qp)
    kernel, const, r_lo, r_hi, shape = fast._keepout
    rng = np.random.default_rng(2)
    big = fastpath.UNBOUNDED
    cases = [_bounds(planner, encs[1], 1), _bounds(planner, encs[1], -1),
             (np.full(shape, -big), np.full(shape, big)),
             (rng.normal(size=shape), rng.normal(size=shape) + 3.0)]
    lo, hi = rng.normal(size=shape), np.full(shape, big)
    lo[7] = np.nan
    cases.append((lo, hi))
    keys = set()
    for lo, hi in cases:
        out = np.zeros_like(fast._b)
        lo_max, hi_min = kernel(out, const, r_lo, lo, r_hi, hi)
        key = (bool(lo_max > -0.5 * big), bool(hi_min < 0.5 * big))
        ref = fast.data.b([lo, hi])
        rows = np.r_[r_lo:r_lo + shape[0], r_hi:r_hi + shape[0]]
        assert np.array_equal(out[rows], ref[rows], equal_nan=True)
        assert key == fast._key(lo, hi)
        keys.add(key)
    assert keys == {(True, False), (False, True), (False, False), (True, True)}


@pytest.mark.parametrize("method", fastpath.METHODS)
def test_a_mesh_without_keepout_samples_builds_and_solves(method):
    """A scenario without a conflict has no keep-out samples: its bounds are empty parameters,
    which CVXPY leaves out of the problem (the fast path used to refuse the planner with
    "internal: fast path needs every parameter of the problem")."""
    sc = load_scenario("no_conflict")
    planner = Planner(sc)
    assert planner.qp.lo.size == 0
    plain = planner.qp.solve(np.zeros(0), np.zeros(0))
    fast = FastQP(planner.qp, method).solve(np.zeros(0), np.zeros(0))
    assert plain.status == fast.status == OPTIMAL
    assert fast.objective == pytest.approx(plain.objective, abs=1e-9)
    np.testing.assert_allclose(fast.z, plain.z, atol=1e-6)
    result = Planner(sc, fast=True).solve()
    assert result.status == OPTIMAL and result.verification.ok and result.cost == 0.0
