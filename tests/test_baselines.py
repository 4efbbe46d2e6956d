"""Practitioners' baselines on exact ZOH grids (cvxavoid.baselines): structure and agreement.

Timings are not asserted (they depend on the machine and its load); the benchmark reports them.
"""

import json
import math
import os

import numpy as np
import pytest
import scipy.linalg

from cvxavoid import baselines
from cvxavoid.baselines import ZOHGrid, build_baseline
from cvxavoid.bench import outside_solver_fraction
from cvxavoid.evidence.reference import channel_model
from cvxavoid.exceptions import ProblemError
from cvxavoid.library import LibraryError
from cvxavoid.scenario import load_scenario

pytest.importorskip("piqp")


@pytest.fixture(scope="module")
def sim1_solution():
    """Simulation I on a coarse uniform ZOH grid, solved by the PIQP baseline."""
    sc = load_scenario("simulation1")
    grid = ZOHGrid(sc, 60)
    out = build_baseline("piqp", grid, 1).solve(sc)
    assert out.status == "optimal"
    return sc, grid, out


def _propagate(sc, x0, u, s):
    """State after holding ``u`` for ``s`` seconds from ``x0`` (SI), by scipy's expm."""
    a, b, _ = channel_model(sc)
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = a, b
    ex = scipy.linalg.expm(big * s)
    return ex[:n, :n] @ x0 + ex[:n, n] * u


def test_deviation_polynomial_is_the_exact_zoh_response(sim1_solution):
    sc, grid, out = sim1_solution
    x, u = grid.unpack(out.z)
    poly = grid.deviation_polynomials(out.z)
    h = grid.t[1] - grid.t[0]
    scale = np.max(np.abs(x[:, 0]))
    assert scale > 1.0  # a real maneuver
    # at the end of every step the polynomial lands on the next grid state
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(h, poly.T), x[1:, 0], atol=1e-9 * scale)
    # and between steps it is the matrix-exponential response
    for k in (0, 17, 29, 30, 45):
        for frac in (0.25, 0.5, 0.8):
            want = _propagate(sc, x[k], u[k], frac * h)[0]
            got = np.polynomial.polynomial.polyval(frac * h, poly[k])
            assert got == pytest.approx(want, abs=1e-9 * scale)


def test_min_separation_is_taken_between_steps(sim1_solution):
    sc, grid, out = sim1_solution
    sep, when = grid.min_separation(sc, out.z)
    x, u = grid.unpack(out.z)
    # independent: distance on a dense expm-propagated sampling of the steps near the minimum
    e = np.array([-1.0, 0.0, 0.0])  # left of a northbound route
    intr, own = sc.intruders[0], sc.own
    h = grid.t[1] - grid.t[0]
    s = np.linspace(0.0, h, 201)
    a, b, _ = channel_model(sc)
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = a, b
    step = scipy.linalg.expm(big * (s[1] - s[0]))  # one sub-step of the held input, exactly
    k0 = int(when // h)
    ks = np.arange(max(k0 - 3, 0), min(k0 + 4, grid.n_steps))
    d = []
    for k in ks:
        xa = np.r_[x[k], u[k]]
        for j in range(len(s)):
            d.append(xa[0])
            if j + 1 < len(s):
                xa = step @ xa
        assert xa[:n] == pytest.approx(x[k + 1], rel=1e-8, abs=1e-9)  # lands on the next state
    d = np.asarray(d)  # (len(ks) * 201,)
    t = np.concatenate([grid.t[k] + s for k in ks])
    p_own = np.asarray(own.position) + t[:, None] * np.asarray(own.velocity) + d[:, None] * e
    p_int = np.asarray(intr.position) + t[:, None] * np.asarray(intr.velocity)
    dense = np.linalg.norm(p_int - p_own, axis=1)
    at_steps = min(
        np.linalg.norm(np.asarray(intr.position) + t * np.asarray(intr.velocity)
                       - np.asarray(own.position) - t * np.asarray(own.velocity) - d * e)
        for t, d in zip(grid.t, x[:, 0], strict=True)
    )
    assert sep <= min(dense) + 1e-9
    assert sep == pytest.approx(min(dense), abs=1e-5)  # 201 samples per 1 s step: ~2e-6 m apart
    assert sep < at_steps - 1e-3  # on this coarse grid the path cuts in between the steps
    assert sep < sc.safety_distance


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: build_baseline("gurobi", ZOHGrid(load_scenario("simulation1"), 10), 1), ValueError,
         "baseline: unknown"),
        (lambda: ZOHGrid(load_scenario("simulation1"), 1), ValueError, "n_steps: must be at least 2"),
        (lambda: ZOHGrid(load_scenario("simulation1"), t=np.array([0.0, 2.0, 1.0, 60.0])), ValueError,
         "t: must be increasing"),
        (lambda: ZOHGrid(load_scenario("simulation1").replace(maneuver="free"), 10), ProblemError,
         "only 'lateral' and 'vertical'"),
        (lambda: baselines.run(quick=True, baselines=("nope",), log=lambda s: None), ValueError,
         "baselines: unknown"),
        (lambda: baselines.coarsest_passing(bool, ()), ValueError, "levels: must not be empty"),
        (lambda: baselines.coarsest_passing(bool, (10,), rtol=0.0), ValueError, "rtol: must be positive"),
        (lambda: outside_solver_fraction(0.1, 0.0), ValueError, "wall: must be positive"),
    ],
)
def test_errors(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def _fake(threshold, slow_from=None):
    """A criterion that passes from ``threshold`` on (the coarsest qualifying level), is too slow
    to go finer from ``slow_from`` on, and records what was asked."""
    asked = []

    def test(level):
        asked.append(level)
        if level >= threshold:
            return True
        return None if slow_from is not None and level >= slow_from else False

    return test, asked


@pytest.mark.parametrize(
    ("threshold", "levels", "kw"),
    [
        (487, (50, 100, 200, 400, 800), {}),  # vertical_crossing-like: fails at 400, passes at 800
        (401, (50, 100, 200, 400, 800), {}),  # just above a failing level
        (800, (50, 100, 200, 400, 800), {}),  # exactly a listed level: nothing coarser passes
        (1234, (50, 100, 200, 400, 800), {"extend": 3, "largest": 3200}),  # beyond the list
        (13, (50, 100, 200), {"extend": 3}),  # the coarsest listed passes: halved down, then bisected
        (57, (25, 100), {}),  # a wide bracket (quick mode's levels)
    ],
)
def test_coarsest_passing_finds_a_coarser_passing_level(threshold, levels, kw):
    test, asked = _fake(threshold)
    found = baselines.coarsest_passing(test, levels, **kw)
    n, lo = found["chosen"], found["failing"]
    assert n >= threshold and lo < threshold  # passes; the level below fails
    assert n <= (1.0 + baselines.REFINE_RTOL) * lo  # within 10 %: at most 10 % above the coarsest
    assert n <= 1.1 * threshold + 1
    assert [lv for lv, _ in found["tried"]] == asked and len(set(asked)) == len(asked)
    assert all(v == (lv >= threshold) for lv, v in found["tried"])
    assert found["ratio"] == pytest.approx(n / lo)
    if threshold <= max(levels):  # doubling then stopping at the first pass: no finer level tried
        assert max(asked) == min(lv for lv in levels if lv >= threshold)


def test_coarsest_passing_without_a_passing_level():
    # too slow at 400 (and failing): nothing finer is tried, nothing chosen
    test, asked = _fake(10_000, slow_from=400)
    found = baselines.coarsest_passing(test, (50, 100, 200, 400, 800), extend=3, largest=3200)
    assert found["chosen"] is None and found["failing"] is None and asked == [50, 100, 200, 400]
    # never passing, extension bounded by `largest`
    test, asked = _fake(10_000)
    found = baselines.coarsest_passing(test, (100, 200), extend=5, largest=1600)
    assert found["chosen"] is None and asked == [100, 200, 400, 800, 1600]
    # graded levels (1 / dt_fine) snap to the same 3-digit fine steps as the rows
    test, asked = _fake(1 / 0.07)
    found = baselines.coarsest_passing(test, [1 / dt for dt in (0.4, 0.2, 0.1, 0.05)],
                                       snap=lambda x: 1 / baselines._dt_of(x))
    assert baselines._dt_of(found["chosen"]) <= 0.07 < baselines._dt_of(found["failing"])
    assert found["chosen"] <= 1.1 * found["failing"]


@pytest.mark.parametrize(
    ("solver", "wall", "want"),
    [(0.3, 1.0, 0.7), (0.0, 1.0, 1.0), (1.2, 1.0, 0.0), (1.0, 1.0, 0.0)],
)
def test_outside_solver_fraction_is_clipped(solver, wall, want):
    assert outside_solver_fraction(solver, wall) == pytest.approx(want)


def _row(method, ratio=None, qualifies=True, unqualified=False, failures=0, outside=None):
    return {"scenario": "s", "method": method, "resolution": "N = 10", "qualifies": qualifies,
            "unqualified": unqualified, "failures": failures, "ratio_to_fast": ratio,
            "outside_solver_fraction_median": outside}


@pytest.mark.parametrize(
    ("fast", "ipopt", "clarabel", "want"),
    [
        # equal accuracy and safety: the ratios decide (20x and 5x)
        (_row("planner fast", 1.0, outside=0.4), _row("ipopt", 25.0), _row("cvxpy-clarabel", 4.0),
         [True, False, True]),
        # a baseline that qualified nowhere (its finest grid shown): not established
        (_row("planner fast", 1.0, outside=0.6), _row("ipopt", 30.0, qualifies=False, unqualified=True),
         _row("cvxpy-clarabel", 6.0), [None, True, False]),
        # the planner itself misses (a) + (b), or fails: no ratio target established
        (_row("planner fast", 1.0, qualifies=False, outside=0.5), _row("ipopt", 30.0),
         _row("cvxpy-clarabel", 6.0), [None, None, True]),
        (_row("planner fast", 1.0, failures=1, outside=0.5), _row("ipopt", 30.0),
         _row("cvxpy-clarabel", 6.0), [None, None, True]),
    ],
)
def test_targets_hold_only_at_equal_accuracy_and_safety(fast, ipopt, clarabel, want):
    report = {"scenarios": [{"scenario": "s"}], "summary": [fast, ipopt, clarabel]}
    got = baselines.targets(report)
    assert [t["met"] for t in got] == want
    assert all(bool(t["note"]) == (t["met"] is None) for t in got)
    assert got[0]["against"] == "N = 10"


@pytest.mark.parametrize(("passes", "walls", "sleeps"), [
    (3, [0.001], [0.5, 0.5]),          # fast: every pass, each further one after the gap
    (3, [baselines.ONE_PASS_S + 1], []),  # slow: one pass only, no gap
    (1, [0.001], []),
])
def test_passes_keep_the_fastest_and_pause_between_passes(monkeypatch, passes, walls, sleeps):
    """``_passes``: the first pass's answers, each encounter's fastest pass, and the pause
    (``gap_s``) before each further pass (the library query's passes are spaced so)."""
    slept, log = [], []
    monkeypatch.setattr(baselines.time, "sleep", slept.append)

    def solve(enc):
        log.append((enc, walls[0] * (1 + 0.1 * ((len(log) * 7) % 3))))  # varies between passes
        return log[-1]

    first, fastest = baselines._passes(solve, ["a", "b"], passes, lambda r: r[1], gap_s=0.5)
    assert slept == sleeps
    assert len(log) == 2 * (len(sleeps) + 1) and first == log[:2]
    assert fastest == [min((x for x in log if x[0] == e), key=lambda x: x[1]) for e in "ab"]


def _lib_row(method, ratio, kind="baseline", within=None, **kw):
    return dict(_row(method, **kw), kind=kind, ratio_to_library=ratio, within_cost_rtol=within)


@pytest.mark.parametrize(
    ("query", "want"),
    [
        # the query meets (a) and (b): equal where the method does too
        (_lib_row("library query", 1.0, kind="library", within=2), [True, False, False]),
        # the query misses (a) on an encounter, or fails: equal nowhere, the note says why
        (_lib_row("library query", 1.0, kind="library", within=1, qualifies=False),
         [False, False, False]),
        (_lib_row("library query", 1.0, kind="library", within=2, failures=1), [False, False, False]),
    ],
)
def test_library_comparisons_are_equal_only_where_both_qualify(query, want):
    others = [_lib_row("planner fast", 8.0, kind="planner"),
              _lib_row("ipopt", 400.0, qualifies=False, unqualified=True),
              _lib_row("piqp", 7.0, failures=1)]
    report = {"scenarios": [{"scenario": "s", "library": True, "encounters": 2}],
              "summary": [others[0], query, *others[1:]]}
    got = baselines.library_comparisons(report)
    assert [c["method"] for c in got] == ["planner fast", "ipopt", "piqp"]
    assert [c["equal"] for c in got] == want
    assert [c["ratio"] for c in got] == [8.0, 400.0, 7.0]
    assert all(bool(c["note"]) == (not c["equal"]) for c in got)
    if not query["qualifies"]:
        assert "the query does not meet (a) and (b) on every encounter (1 of 2 within (a))" in got[0]["note"]
    assert "no resolution tried" in got[1]["note"]
    # a bundled scenario (no query) has no comparison rows
    assert baselines.library_comparisons({"scenarios": [{"scenario": "s"}], "summary": others}) == []


@pytest.fixture(scope="module")
def quick():
    pytest.importorskip("casadi")
    return baselines.run(quick=True, log=lambda s: None)


@pytest.mark.slow
def test_quick_report_structure_and_outputs(quick, tmp_path):
    json.dumps(quick, allow_nan=False)  # strict JSON
    assert quick["options"]["quick"] is True
    (sc,) = quick["scenarios"]
    assert sc["scenario"] == "vertical_crossing" and sc["encounters"] == 2
    assert all(r is not None and r > 0 for r in sc["references"])
    assert [p["method"] for p in sc["planners"]] == ["planner fast", "planner plain"]
    seen = {(r["method"], r["n_steps"]) for r in sc["baselines"]}
    uniform = [b for b in baselines.BASELINES if b != "piqp-graded"]
    assert {(m, n) for m, n in seen if m != "piqp-graded"} == {(b, n) for b in uniform for n in (25, 100)}
    assert [r["dt_fine"] for r in sc["baselines"] if r["method"] == "piqp-graded"] == [0.1]
    rows = {r["method"] for r in quick["summary"]}
    assert rows == {"planner fast", "planner plain", *baselines.BASELINES}
    for p in sc["planners"]:
        assert p["failures"] == 0
        # a timing: only its form is tested (each solver call's report is clipped to the wall
        # time around it, so the fraction is in [0, 1] even where a solver's clock reads more)
        assert 0.0 <= p["outside_solver_fraction"]["min"] <= p["outside_solver_fraction"]["max"] <= 1.0
        # both solver times are recorded; call_parts' (every QP of the call) is clipped per QP to
        # the wall time around it, timings["solver"] (the search's QPs) is the solvers' own
        # report, which can read more than the wall time (seen once in CI: 69 ms reported in a
        # 48 ms call), so no inequality between them is asserted: it is a timing
        assert p["solver_time"]["median"] >= 0.0 and p["search_solver_time"]["median"] >= 0.0
        assert all(c["solver"] <= c["wall"] + 1e-12 for c in p["calls"])
        assert list(p["parts"]) == list(quick["call_parts"])
        assert p["parts_mean"]["other"] >= 0.0  # the parts do not exceed the whole call
    # issue 15's targets say what the summary says
    by_method = {r["method"]: r for r in quick["summary"]}
    got = {t["target"]: t["met"] for t in baselines.targets(quick)}
    fast = by_method["planner fast"]
    for b, least in baselines.TARGETS:
        row = by_method[b]
        equal = row["qualifies"] and not row["unqualified"] and fast["qualifies"] and fast["failures"] == 0
        want = (row["ratio_to_fast"] >= least) if equal else None
        assert got[f"whole call >= {least:g}x faster than {b}"] == want
    frac = by_method["planner fast"]["outside_solver_fraction_median"]
    limit = baselines.OUTSIDE_TARGET
    assert got[f"<= {limit:.0%} outside the QP solver"] == (frac <= limit)
    paths = baselines.write_outputs(quick, str(tmp_path / "b.json"), str(tmp_path / "b.md"))
    assert json.loads((tmp_path / "b.json").read_text())["summary"] == quick["summary"]
    md = (tmp_path / "b.md").read_text()
    assert len(paths) == 2 and "## Side by side" in md and "vertical_crossing" in md


@pytest.mark.slow
def test_quick_agreement(quick):
    (sc,) = quick["scenarios"]
    floor = sc["separation_floor"]
    rows = {(r["method"], r["n_steps"]): r for r in sc["baselines"]}
    # the ZOH QP's cost converges to the fine-grid reference as N grows
    coarse, fine = rows["cvxpy-clarabel", 25], rows["cvxpy-clarabel", 100]
    assert fine["cost_error_max_abs"] < coarse["cost_error_max_abs"]
    assert fine["cost_error_max_abs"] < baselines.COST_RTOL
    for n in (25, 100):
        cert = rows["cvxpy-clarabel", n]
        # the same QP through PIQP's own API: the same optimum
        for a, b in zip(cert["costs"], rows["piqp", n]["costs"], strict=True):
            assert b == pytest.approx(a, rel=1e-5)
        # IPOPT on the nonconvex ZOH problem never below the certified same-grid optimum
        nlp = rows["ipopt", n]
        assert nlp["compared"] == sc["encounters"] and nlp["below_certified"] == 0
        for r in (cert, nlp):  # the verdicts say what the numbers say
            assert r["meets_separation"] == (r["min_separation"] >= floor)
            assert r["meets_cost"] == (r["cost_error_max_abs"] <= baselines.COST_RTOL)
            assert r["qualifies"] == (r["meets_cost"] and r["meets_separation"] and r["failures"] == 0)
    for b, n in sc["chosen"].items():
        mine = [r for r in sc["baselines"] if r["method"] == b]
        assert n == min((r["n_steps"] for r in mine if r["qualifies"]), default=None)
        found = sc["search"][b]
        assert found["chosen_n_steps"] == n and len(found["tried"]) == len(mine)
        if found["failing_n_steps"] is not None:  # refined: the bracket is within REFINE_RTOL
            assert found["ratio"] <= 1.0 + baselines.REFINE_RTOL
    assert all(math.isfinite(c) for c in rows["piqp", 100]["costs"])
    (graded,) = [r for r in sc["baselines"] if r["method"] == "piqp-graded"]
    assert graded["grid"] == "graded, dt_fine = 0.1 s" and graded["failures"] == 0
    assert graded["cost_error_max_abs"] < baselines.COST_RTOL


def test_benchmarks_run_dispatches_baselines(monkeypatch):
    from benchmarks import run as runner

    seen = []
    monkeypatch.setattr(baselines, "main", lambda argv: seen.append(list(argv)) or 0)
    assert runner.main(["baselines", "--quick"]) == 0
    assert seen == [["--quick"]]


@pytest.fixture(scope="module")
def tiny_library(tmp_path_factory):
    """A tiny library (2 speeds x 5 half-windows, the preset's vehicle and r_n): its directory."""
    from cvxavoid.library import LibrarySpec, build_library

    spec = LibrarySpec.from_dict({"name": "tiny", "speeds": [3.0, 8.0],
                                  "half_windows": [0.0, 1.25, 2.5, 3.75, 5.0]})
    root = tmp_path_factory.mktemp("lib") / "tiny"
    build_library(spec, root, workers=1, progress=False)
    return root


@pytest.mark.slow
def test_library_plan_check_is_exact_against_dense_sampling(tiny_library):
    """The library query's cost and separation, recomputed independently: equal to the query's
    own cost (its kernel integrates the same plan another way) and to a dense distance, and the
    separation at least the query's verified lower bound."""
    from cvxavoid.library import Library
    from cvxavoid.library.spec import random_encounter

    lib = Library.open(tiny_library)
    spec = lib.spec
    rng = np.random.default_rng(3)
    for _ in range(3):
        sc = random_encounter(spec, rng)
        res = lib.query(sc)
        assert res.source == "library"
        cost, sep, excess = baselines.library_plan_check(res, sc)
        assert cost == pytest.approx(res.cost, rel=1e-7)
        t = np.linspace(0.0, sc.horizon, 200_001)
        dense = np.linalg.norm(res.position_at(t) - sc.intruders[0].at(t), axis=1).min()
        assert sep <= dense + 1e-9 and sep == pytest.approx(dense, abs=1e-6)
        assert sep >= res.min_separation - 1e-9  # the query's bound is a lower bound
        assert excess == 0.0
    # exact against any track, not only the one planned for: the same plan, intruder 3 m lower
    intr = sc.intruders[0]
    low = sc.replace(intruders=(type(intr)(tuple(intr.p0 - [0.0, 0.0, 3.0]), intr.velocity),))
    dense_low = np.linalg.norm(res.position_at(t) - low.intruders[0].at(t), axis=1).min()
    assert baselines.library_plan_check(res, low)[1] == pytest.approx(dense_low, abs=1e-6)
    assert abs(dense_low - dense) > 0.1


@pytest.mark.slow
def test_library_scenarios_are_served_and_reported(tiny_library):
    """The library's table: its scenarios are in the library's domain (the query serves them and
    their perturbed encounters), and the report's library row says what its numbers say."""
    from cvxavoid.library import Library

    lib = Library.open(tiny_library)
    for name in baselines.LIBRARY_SCENARIOS:
        assert lib.query(baselines.library_scenario(name)).source == "library", name
    rep = baselines.run(encounters=2, scenarios=["library-v4"], n_steps=(100,), dt_fine=(0.1,),
                        baselines=("piqp",), passes=1, log=lambda s: None, library=str(tiny_library))
    (sc,) = rep["scenarios"]
    assert sc["library"] and [p["method"] for p in sc["planners"]] == [
        "planner fast", "planner plain", "library query"]
    q = sc["planners"][2]
    assert q["sources"] == ["library", "library"] and q["fallbacks"] == 0
    assert q["within_cost_rtol"] == sum(abs(e) <= baselines.COST_RTOL for e in q["cost_errors"])
    assert q["min_separation"] >= sc["separation_floor"]
    # the independent cost is the plan's: a hair from what the query reports for it
    for c, qc in zip(q["costs"], q["query_costs"], strict=True):
        assert c == pytest.approx(qc, rel=1e-7)
    row = next(r for r in rep["summary"] if r["method"] == "library query")
    assert row["ratio_to_library"] == pytest.approx(1.0) and row["library_scenario"]
    comp = baselines.library_comparisons(rep)
    others = [r for r in rep["summary"] if r["kind"] != "library"]
    assert [c["method"] for c in comp] == [r["method"] for r in others]
    for c, r in zip(comp, others, strict=True):
        assert c["ratio"] == pytest.approx(r["wall"]["median"] / q["wall"]["median"])
    text = baselines.render_markdown(rep)
    assert "## The library's query path" in text and "### The query against each method" in text


@pytest.mark.parametrize(
    ("spec", "exc", "match"),
    [
        ({"normalized_safety": 4.0}, ValueError,
         r"library: .*small has r_n = 4 s; the library scenarios need 5 s"),
        ({"weights": {"deviation": 1.0, "input": 1.0}}, LibraryError, r"weights: differs"),
        ({}, LibraryError, r"not a library directory"),
    ],
)
def test_open_library_refuses_a_library_for_other_encounters(tmp_path, spec, exc, match):
    """``--library DIR``: a library whose r_n, weights (vehicle, limits) differ from the library
    scenarios', or no library at all, is refused before anything is timed."""
    from cvxavoid.library import LibrarySpec, build_library

    root = tmp_path / "small"
    if spec:  # the smallest library: one solved half-window (w = r_n) at 2 speeds
        rn = spec.get("normalized_safety", 5.0)
        build_library(LibrarySpec.from_dict({"name": "small", "speeds": [3.0, 8.0],
                                             "half_windows": [0.0, rn], **spec}),
                      root, workers=1, progress=False)
    with pytest.raises(exc, match=match):
        baselines._open_library(str(root), lambda s: None)


def test_open_library_builds_into_a_directory_it_removes(tiny_library, monkeypatch):
    """Without ``--library`` the preset is built into a temporary directory, removed once the
    library is loaded (here the build is a copy of the tiny library, to stay cheap)."""
    import shutil

    import cvxavoid.library as library_pkg

    built = []

    def fake_build(spec, root, **kw):
        assert spec.name == "simulation2"
        shutil.copytree(tiny_library, root, dirs_exist_ok=True)
        built.append(root)

    monkeypatch.setattr(library_pkg, "build_library", fake_build)
    lib, info = baselines._open_library(None, lambda s: None)
    assert len(built) == 1 and not os.path.exists(built[0])
    assert info["directory"] is None and info["build_s"] >= 0.0 and info["name"] == "tiny"
    assert lib.query(baselines.library_scenario("library-v4")).source == "library"


def test_call_parts_are_exclusive_and_restored():
    """The parts of a whole planner call add up to its wall time without counting a nested call
    twice (``other`` >= 0), the solver part is the QP solver's own time, and the wrapped methods
    are the originals again after the block."""
    import time

    from cvxavoid.bench import CALL_PARTS, call_parts
    from cvxavoid.convex.planner import Planner

    originals = (Planner._search, Planner._verify, Planner.__dict__["_result"])
    planner = Planner(load_scenario("vertical_crossing"))
    with call_parts() as parts:
        assert Planner._search is not originals[0]
        t0 = time.perf_counter()
        res = planner.solve()
        wall = time.perf_counter() - t0
        got = parts.take(wall)
        assert parts.take(0.0)["solver"] == 0.0  # take() resets
    assert (Planner._search, Planner._verify, Planner.__dict__["_result"]) == originals
    assert list(got) == list(CALL_PARTS)
    assert all(v >= 0.0 for v in got.values()), got
    assert sum(got.values()) == pytest.approx(wall)
    assert res.timings["rebuilds"] == 0 and res.timings["refinements"] == 0
    assert got["solver"] == pytest.approx(res.timings["solver"])  # one search: the same QPs
    assert got["solver"] > 0.0 and got["verify"] > 0.0 and got["result"] > 0.0
