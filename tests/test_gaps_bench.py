"""Gaps left by earlier sessions in the benchmark tooling: :func:`cvxavoid.bench.call_parts`'
target table, and the baselines' early stop (:data:`cvxavoid.baselines.STOP_FAILURES`).

Cheap: nothing here builds a planner or solves a QP."""

from __future__ import annotations

import math
import re

import pytest

from cvxavoid import baselines, bench
from cvxavoid.bench import CALL_PARTS, CALL_TARGETS, call_parts, call_targets
from cvxavoid.scenario import load_scenario


# ------------------------------------------------------------------ call_parts' target table
def test_every_call_target_exists_and_every_timed_part_has_one():
    """Every entry of CALL_TARGETS resolves to a function defined on its owner itself (what
    call_parts wraps and restores), and every part of CALL_PARTS but the solver's own time and
    the remainder is timed by at least one target: a renamed method fails here, not as time
    silently booked as ``other``."""
    targets = call_targets()
    assert len(targets) == sum(len(names) for names in CALL_TARGETS.values())
    assert {part for *_, part in targets} == set(CALL_PARTS) - {"solver", "other"}
    for owner, attr, fn, _ in targets:
        assert vars(owner)[attr] is fn and callable(fn)
    with call_parts():
        assert all(vars(owner)[attr] is not fn for owner, attr, fn, _ in targets)
    assert all(vars(owner)[attr] is fn for owner, attr, fn, _ in targets)


BAD_TARGETS = [
    ({"search": ("cvxavoid.convex.planner:Planner._no_such_search",)},
     r"CALL_TARGETS\['search'\]: cvxavoid.convex.planner:Planner._no_such_search: no "
     r"'_no_such_search' defined on Planner \(renamed or removed\?\)"),
    ({"search": ("cvxavoid.convex.no_such_module:Planner._search",)},
     r"CALL_TARGETS\['search'\]: cvxavoid.convex.no_such_module:Planner._search: No module named"),
    ({"search": ("cvxavoid.convex.planner:NoSuchPlanner._search",)},
     r"CALL_TARGETS\['search'\]: .*has no attribute 'NoSuchPlanner'"),
    # inherited, not defined on the class itself: wrapping it there would not restore it
    ({"verify": ("cvxavoid.bench:CallParts.__repr__",)},
     r"CALL_TARGETS\['verify'\]: cvxavoid.bench:CallParts.__repr__: no '__repr__' defined on CallParts"),
    ({"searching": ("cvxavoid.convex.planner:Planner._search",)},
     r"CALL_TARGETS: 'searching' is not a timed part of CALL_PARTS"),
    ({"other": ("cvxavoid.convex.planner:Planner._search",)},
     r"CALL_TARGETS: 'other' is not a timed part of CALL_PARTS"),
]


@pytest.mark.parametrize(("change", "match"), BAD_TARGETS)
def test_a_missing_call_target_raises_before_anything_is_wrapped(monkeypatch, change, match):
    from cvxavoid.convex.planner import Planner

    before = dict(vars(Planner))
    monkeypatch.setattr(bench, "CALL_TARGETS", {**CALL_TARGETS, **change})
    with pytest.raises(LookupError, match=match), call_parts():
        pass  # pragma: no cover - not reached
    assert dict(vars(Planner)) == before  # nothing left wrapped


# ------------------------------------------------------------------ baselines' early stop
class _FailingBaseline:
    """A baseline whose every answer fails (as OSQP at its CVXPY defaults did), counting calls."""

    def __init__(self, status: str = "failed: solver_error") -> None:
        self.status, self.calls = status, 0

    def solve(self, encounter) -> baselines.Outcome:
        self.calls += 1
        return baselines.Outcome(self.status, math.nan, None, {}, 1e-3, 5e-4, 1)


class _Grid:
    n_steps, nz = 50, 400


def test_a_failing_baseline_stops_at_stop_failures(monkeypatch):
    """A baseline's first pass stops at the STOP_FAILURES-th failed answer, makes no further
    pass, is disqualified and says so; one that answers keeps going over every encounter and
    makes every pass."""
    fake = _FailingBaseline()
    monkeypatch.setattr(baselines, "build_baseline", lambda name, grid, n: fake)
    encounters, refs = [f"encounter {k}" for k in range(10)], [1.0] * 10
    base = load_scenario("simulation1")
    rec, outs = baselines._baseline_row("fake", _Grid(), encounters, refs, base, passes=3)
    stop = baselines.STOP_FAILURES
    assert 0 < stop < len(encounters)
    assert fake.calls == 1 + stop  # the base encounter (untimed), then the first pass only
    assert len(outs) == rec["stopped_after"] == rec["failures"] == stop
    assert rec["qualifies"] is False and rec["statuses"] == ["failed: solver_error"] * stop
    assert rec["note"] == f"stopped after {stop} encounters at {stop} failures"

    answering = _FailingBaseline("optimal")  # answers (at no cost: nan, so it cannot qualify)
    monkeypatch.setattr(baselines, "build_baseline", lambda name, grid, n: answering)
    rec, outs = baselines._baseline_row("fake", _Grid(), encounters, refs, base, passes=3)
    assert answering.calls == 1 + 3 * len(encounters) and len(outs) == len(encounters)
    assert "stopped_after" not in rec and rec["failures"] == 0
    assert not re.search("stopped", rec.get("note", ""))
