"""The benchmark runner (cvxavoid.bench; python -m benchmarks.run): structure, agreement, failures.

Timings are not asserted (they depend on the machine and its load).
"""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from cvxavoid import bench
from cvxavoid.evidence.nlp import casadi_available
from cvxavoid.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
HEADLINE = ("resolve_median_s", "solver_time_median_s", "ipopt_median_s", "speedup_vs_ipopt",
            "overhead_ratio")


@pytest.fixture(scope="module")
def quick():
    """The quick benchmark (every family and quick method), with 2 instead of 5 re-solves of
    the headline problem: the runner's structure does not need more (~25 s on 2 cores)."""
    return bench.run(quick=True, encounters=2, log=lambda s: None)


@pytest.mark.slow
def test_quick_report_structure(quick):
    assert set(quick) >= {"machine", "options", "records", "agreement", "headline", "notes", "elapsed_s"}
    assert quick["options"]["quick"] is True
    json.dumps(quick, allow_nan=False)  # strict JSON: no nan / inf
    h = quick["headline"]
    for key in HEADLINE:
        assert key in h
    for key in ("resolve_median_s", "solver_time_median_s", "search_solver_time_median_s", "overhead_ratio"):
        assert h[key] > 0
    # the overhead ratio divides the certified re-solve by the solver time of its own QPs (the
    # result's timings["solver"]), not by every QP of the call (call_parts' solver)
    assert h["overhead_ratio"] == pytest.approx(h["resolve_median_s"] / h["search_solver_time_median_s"])
    fast = next(r for r in quick["records"] if r["method"] == "fast" and r["label"] == "default")
    assert 0.0 <= fast["outside_solver"]["min"] <= fast["outside_solver"]["max"] <= 1.0
    if casadi_available():
        assert h["ipopt_median_s"] > 0 and h["speedup_vs_ipopt"] > 0
        assert h["ipopt_never_below_certified"] is True
    else:
        assert h["ipopt_median_s"] is None and h["speedup_vs_ipopt"] is None
    families = {r["family"] for r in quick["records"]}
    assert {"sim1-single", "sim1-multi", "random"} <= families
    methods = {r["method"] for r in quick["records"]}
    assert {"clarabel", "osqp", "scs", "fast"} <= methods
    for r in quick["records"]:
        assert r["status"]  # every run has a status, failures included
        for key in ("build_s", "first_solve_s", "resolve", "search", "solver_time", "cost", "rel_ref",
                    "min_separation"):
            assert key in r


@pytest.mark.slow
def test_clarabel_and_osqp_agree(quick):
    by = {}
    for r in quick["records"]:
        by.setdefault(r["problem"], {})[r["method"]] = r
    compared = 0
    for recs in by.values():
        if "clarabel" not in recs or "osqp" not in recs:
            continue
        a, b = recs["clarabel"], recs["osqp"]
        for ca, cb, sa, sb in zip(a["encounter_costs"], b["encounter_costs"], a["encounter_status"],
                                  b["encounter_status"], strict=False):
            if sa == sb == "optimal":  # both certified and verified
                assert abs(cb / ca - 1) <= bench.AGREEMENT_RTOL, (a["problem"], ca, cb)
                compared += 1
    assert compared >= 2
    assert all(a["ok"] is not False for a in quick["agreement"])


@pytest.mark.slow
def test_fast_path_equals_plain_in_the_report(quick):
    for r in quick["records"]:
        if r["method"] != "fast":
            continue
        plain = next(p for p in quick["records"]
                     if p["problem"] == r["problem"] and p["method"] == "clarabel")
        assert r["certified"]
        for a, b in zip(plain["encounter_costs"], r["encounter_costs"], strict=True):
            # Clarabel's absolute gap tolerance limits its own relative accuracy on tiny costs
            assert b == pytest.approx(a, rel=1e-5)


@pytest.mark.slow
def test_failures_are_rows(quick, tmp_path):
    sc = load_scenario("simulation1")
    prob = bench.Problem("sim1 bogus", "sim1-multi", sc, "bogus",
                         methods=(bench.Method("nosuch", "qp", "NOSUCHSOLVER"), bench.METHODS[0]))
    recs = bench._run_problem(prob, True, 1, 0, lambda s: None)
    assert [r["method"] for r in recs] == ["nosuch", "clarabel"]
    assert recs[0]["status"] == "error" and "NOSUCHSOLVER" in recs[0]["note"]
    report = dict(quick, records=quick["records"] + recs)
    table = bench.markdown_table(report)
    assert table.count("\n") == len(report["records"]) + 1
    assert "| nosuch |" in table and "| error (" in table
    paths = bench.write_outputs(report, str(tmp_path / "b.json"), str(tmp_path / "b.csv"),
                                str(tmp_path / "p"), str(tmp_path / "b.md"))
    assert len(paths) == 5
    assert json.loads((tmp_path / "b.json").read_text())["records"][-2]["status"] == "error"
    with open(tmp_path / "b.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(report["records"]) and rows[-2]["status"] == "error"
    for name in ("time_vs_size.png", "accuracy_vs_time.png"):
        assert (tmp_path / "p" / name).stat().st_size > 1000


def test_random_scenarios_are_seeded_conflicts():
    a, b = bench.random_scenarios(3, seed=5), bench.random_scenarios(3, seed=5)
    assert [s.to_dict() for s in a] == [s.to_dict() for s in b]
    assert all(not math.isnan(s.safety_distance) for s in a)


def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "benchmarks.run", "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "--quick" in out.stdout
