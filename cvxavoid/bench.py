"""Benchmark runner: QP solvers, the parametric re-solve path, the fast path and NLP references.

Entry points: :func:`main` (``python -m benchmarks.run`` and ``cvxavoid bench``; options below),
:func:`run` (returns the report as a dict), :func:`markdown_table`, :func:`write_outputs`.

What is measured
----------------
Every *problem* is a base encounter with a discretization (the mesh). On it, every *method*

- builds once (``build_s``: transcription + CVXPY problem, or the NLP; ``compile_s``: CVXPY's
  canonicalization and, for the fast path, the extraction of the canonical matrices and the
  condensed factorization),
- solves the base encounter (``first_solve_s``; its cost is compared with the fine-grid
  reference :func:`cvxavoid.evidence.reference.reference_solve`),
- re-solves a list of *new encounters* on the same mesh (the intruders moved by a few metres,
  seeded; the same list for every method; a prefix of it for the slow solvers). For the QP
  methods a re-solve is :meth:`cvxavoid.convex.planner.Planner.solve`: keep-out bounds, certified
  two-sided side search with lower-bound pruning, QP(s), then the independent continuous-time
  verification and the result. ``search`` is the certified solve (no verification),
  ``resolve`` the whole call (the wall time around it); ``solver`` is the QP solver's own
  reported time over every QP of the call, ``outside_solver`` is
  :func:`outside_solver_fraction` of solver and resolve (median over the re-solves), and
  ``parts`` splits the call into the exclusive parts of :data:`CALL_PARTS`
  (:func:`call_parts`); ``rebuilds`` counts the re-solves done on a copy of the planner
  (fresh discretization or samples). For IPOPT a re-solve is one IPOPT call on the same
  discretized nonconvex problem (:class:`cvxavoid.evidence.nlp.NLPProblem`: same mesh, samples,
  compensation, input and state rows) from the planned route; the NLP is built per encounter,
  outside the timing.

Methods: ``clarabel``, ``osqp``, ``scs``, ``highs`` (the project's parametric CVXPY path with
that solver; the last two in full mode only where they are slow), ``fast`` (the same planner
with :class:`cvxavoid.convex.fastpath.FastQP`, exact warm-started active set), ``fast-clarabel`` and
``fast-osqp`` (full mode: the solvers' own APIs on the extracted matrices, OSQP warm-started
from the previous encounter), ``ipopt`` (CasADi + IPOPT), ``slsqp`` (SciPy, full mode, base
encounter only: it is slow), and for the free maneuver ``scp-clarabel`` / ``scp-osqp``
(:func:`cvxavoid.free.scp.solve_free`) with IPOPT on the same free discretization.

Families: ``sim1-single`` (Simulation I, one LG interval of degree N), ``sim1-multi``
(Simulation I, multi-interval meshes by fine-segment length; ``default`` is the headline
problem), ``random`` (seeded random encounters, as in ``tests/test_properties.py``), ``free``
(SCP). A run that fails is a row with its status, never dropped.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import json
import math
import os
import platform
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from cvxavoid._lazy import on_first_use
from cvxavoid.files import atomic_write
from cvxavoid.jsonable import jsonable
from cvxavoid.scenario import Scenario, Track, load_scenario

np = on_first_use("numpy")  # so that `cvxavoid bench --help` answers without it

__all__ = [
    "Method",
    "Problem",
    "METHODS",
    "AGREEMENT_RTOL",
    "CALL_PARTS",
    "CALL_TARGETS",
    "CallParts",
    "call_targets",
    "call_parts",
    "machine",
    "outside_solver_fraction",
    "perturbed_encounters",
    "random_scenarios",
    "problems",
    "run",
    "summarize",
    "markdown_table",
    "write_outputs",
    "plot_report",
    "main",
]

#: Clarabel and the other QP solvers must agree this closely (relative cost).
AGREEMENT_RTOL = 1e-3
#: Relative slack under which an NLP cost counts as below the certified optimum (IPOPT's
#: constraint tolerance lets it undercut by ~1e-7, and by up to ~5e-6 on tiny costs).
BELOW_RTOL = 1e-5
#: Extra options of solvers that :func:`cvxavoid.convex.problem.solver_options` leaves at defaults.
EXTRA_OPTIONS = {
    # HiGHS's QP solver ran 51 s and failed on Simulation I: bounded, and shown as a failure
    "HIGHS": {"time_limit": 20.0},
}


# ---------------------------------------------------------------------------------------------
# Specifications
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Method:
    """A way of solving a problem.

    Attributes
    ----------
    name : str
        Row label.
    kind : {"qp", "ipopt", "slsqp", "scp"}
    solver : str
        CVXPY solver name (QP kinds).
    fast : str or None
        :class:`~cvxavoid.convex.fastpath.FastQP` method, or None for the plain CVXPY path.
    repeats : (int, int)
        Re-solves in quick and in full mode (``-1``: as many as the problem has encounters).
    quick : bool
        Whether the method runs in quick mode at all.
    only : tuple of str, optional
        Run only on the problems with these labels (slow methods).
    """

    name: str
    kind: str
    solver: str = "CLARABEL"
    fast: str | None = None
    repeats: tuple[int, int] = (-1, -1)
    quick: bool = True
    only: tuple[str, ...] | None = None


METHODS = (
    Method("clarabel", "qp", "CLARABEL"),
    Method("fast", "qp", "CLARABEL", fast="active_set"),
    Method("osqp", "qp", "OSQP", repeats=(0, 3)),
    Method("scs", "qp", "SCS", repeats=(0, 2)),
    Method("highs", "qp", "HIGHS", repeats=(0, 0), quick=False, only=("N=21", "default")),
    Method("fast-clarabel", "qp", "CLARABEL", fast="clarabel", repeats=(0, -1), quick=False),
    Method("fast-osqp", "qp", "OSQP", fast="osqp", repeats=(0, 3), quick=False, only=("N=21", "default")),
    Method("ipopt", "ipopt"),
    Method("slsqp", "slsqp", repeats=(0, 2), quick=False, only=("N=21", "default")),
)
FREE_METHODS = (
    Method("scp-clarabel", "scp", "CLARABEL"),
    Method("scp-osqp", "scp", "OSQP", quick=False),
    Method("ipopt", "ipopt"),
)


@dataclass
class Problem:
    """A benchmark problem: a base encounter, its mesh options and the methods run on it."""

    name: str
    family: str
    scenario: Scenario
    label: str
    methods: tuple[Method, ...] = METHODS
    headline: bool = False
    skip: dict = field(default_factory=dict)  # method name -> reason it is not run


def machine() -> dict:
    """Versions and platform of this run."""
    import clarabel
    import cvxpy
    import osqp
    import scipy

    info = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "cvxpy": cvxpy.__version__,
        "clarabel": clarabel.__version__,
        "osqp": osqp.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }
    for mod in ("scs", "casadi", "numba", "highspy"):
        try:
            info[mod] = __import__(mod).__version__
        except (ImportError, AttributeError):
            info[mod] = None
    try:
        with open("/proc/loadavg") as fh:
            info["loadavg_at_start"] = fh.read().split()[:3]
    except OSError:
        pass
    return info


# ---------------------------------------------------------------------------------------------
# Problem generators
# ---------------------------------------------------------------------------------------------
def perturbed_encounters(base: Scenario, count: int, seed: int = 0, planner=None, *,
                         speed_rtol: float = 0.02) -> list[Scenario]:
    """New conflicting encounters near ``base`` for re-solves on ``base``'s mesh.

    Every intruder's start moves by N(0, 2 m) horizontally and its speed by up to
    ``speed_rtol`` (+-2 %; 0 keeps every relative velocity, hence ``r / |v_r|``: the library's
    encounters); draws whose planned route keeps separation, or (with ``planner``) whose
    keep-out windows leave the mesh's resolved region, are skipped. At most ``50 * count``
    draws.
    """
    from cvxavoid.encounter.analysis import analyze
    from cvxavoid.exceptions import ProblemError

    rng = np.random.default_rng(seed)
    out: list[Scenario] = []
    axis = planner.axis if planner is not None else 1
    for _ in range(50 * max(count, 1)):
        if len(out) >= count:
            break
        intruders = []
        for tr in base.intruders:
            dp = np.r_[rng.normal(0.0, 2.0, 2), 0.0]
            dv = 1.0 + speed_rtol * rng.uniform(-1.0, 1.0)  # drawn even at 0: the same positions
            intruders.append(Track(tuple(tr.p0 + dp), tuple(tr.v * dv)))
        enc = base.replace(intruders=tuple(intruders))
        info = analyze(enc, axis)
        if not any(info.conflicts):
            continue
        if planner is not None:
            try:
                planner.disc.check_covers(info.keepouts)
            except ProblemError:
                continue
        out.append(enc)
    return out


def random_scenarios(count: int, seed: int = 0) -> list[Scenario]:
    """Seeded random conflicting encounters (the distribution of ``tests/test_properties.py``,
    with the closest approach inside [12, 48] s and a miss distance below 0.9 r)."""
    from cvxavoid.encounter.analysis import analyze

    rng = np.random.default_rng(seed)
    out: list[Scenario] = []
    while len(out) < count:
        speed = rng.uniform(2.0, 8.0)
        heading = rng.uniform(0.0, 2 * math.pi)
        own_v = np.array([speed * math.cos(heading), speed * math.sin(heading), 0.0])
        r = rng.uniform(8.0, 30.0)
        maneuver = ("lateral", "vertical")[int(rng.integers(2))]
        intruders = []
        for _ in range(int(rng.integers(1, 3))):
            t_cpa = rng.uniform(12.0, 48.0)
            miss = rng.uniform(0.0, 0.9) * r
            miss_dir, elev = rng.uniform(0.0, 2 * math.pi), rng.uniform(-0.5, 0.5)
            i_speed, i_dir = rng.uniform(0.0, 8.0), rng.uniform(0.0, 2 * math.pi)
            cpa = own_v * t_cpa + miss * np.array(
                [math.cos(miss_dir) * math.cos(elev), math.sin(miss_dir) * math.cos(elev), math.sin(elev)]
            )
            v = np.array([i_speed * math.cos(i_dir), i_speed * math.sin(i_dir), 0.0])
            intruders.append(Track(tuple(cpa - v * t_cpa), tuple(v)))
        if any(np.linalg.norm(tr.p0) <= 1.05 * r for tr in intruders):
            continue
        sc = Scenario(
            own=Track((0.0, 0.0, 0.0), tuple(own_v)),
            intruders=tuple(intruders),
            safety_distance=float(r),
            horizon=60.0,
            maneuver=maneuver,
            name=f"random{len(out)}",
        )
        axis = 1 if maneuver == "lateral" else 2
        if any(analyze(sc, axis).conflicts):
            out.append(sc)
    return out


def problems(quick: bool = False, seed: int = 0) -> list[Problem]:
    """The benchmark problems of a quick or a full run."""
    sim1 = load_scenario("simulation1")
    out = []
    degrees = (21,) if quick else (11, 21, 31, 41, 61, 81)
    for n in degrees:
        sc = sim1.replace(discretization={"mesh": "single", "degree": n}, name=f"sim1-N{n}")
        out.append(Problem(f"sim1 single N={n}", "sim1-single", sc, f"N={n}"))
    seg = (None,) if quick else (3.2, 1.6, None, 0.4, 0.2)
    for s in seg:
        if s is None:
            out.append(Problem("sim1 default", "sim1-multi", sim1, "default", headline=True))
        else:
            sc = sim1.replace(discretization={"segment_duration": s}, name=f"sim1-seg{s:g}")
            out.append(Problem(f"sim1 segments {s:g} s", "sim1-multi", sc, f"{s:g} s"))
    for sc in random_scenarios(2 if quick else 8, seed):
        desc = f"{sc.maneuver}, {len(sc.intruders)} intr., r={sc.safety_distance:.1f}"
        out.append(Problem(f"{sc.name} ({desc})", "random", sc, sc.name))
    free = [("sim1 free", sim1)] if quick else [("sim1 free", sim1), ("near_head_on free",
                                                                       load_scenario("near_head_on"))]
    for name, sc in free:
        out.append(Problem(name, "free", sc.replace(maneuver="free", side="auto"), name, FREE_METHODS))
    return out


# ---------------------------------------------------------------------------------------------
# Measurement
# ---------------------------------------------------------------------------------------------
def _status(res) -> str:
    """``res.status``, qualified when a side's QP failed with this solver and was re-solved
    with Clarabel (so the result is not this solver's alone), when a plan is not certified
    (``solver_error`` with the best of the sides that solved) or when it fails the independent
    verification. Only plain ``optimal`` results enter the cross-solver agreement."""
    out = res.status
    extra = []
    retried = res.certificate.get("fallback_solves", 0)
    if retried:
        extra.append(f"{retried} side(s) re-solved with Clarabel")
    if out == "solver_error" and np.isfinite(res.cost):
        extra.append("plan returned, not certified")
    elif out == "optimal" and res.conflict and not res.certificate.get("certified", True):
        extra.append("not certified")  # a local optimum (SCP)
    if np.isfinite(res.cost) and res.verification is not None and not res.verification.ok:
        extra.append("verification failed")
    return ", ".join([out, *extra])


def _stats(xs: Sequence[float]) -> dict:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    if not xs:
        return {"median": None, "min": None, "max": None, "q1": None, "q3": None}
    q = np.percentile(xs, [25, 75]) if len(xs) > 1 else (xs[0], xs[0])
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "q1": float(q[0]),
            "q3": float(q[1])}


def _size(planner) -> dict:
    qp = planner.qp
    plain = getattr(qp, "plain", qp)
    rows = sum(c.size for c in plain.problem.constraints)
    return {
        "segments": len(planner.disc.mesh.degrees),
        "points": int(sum(planner.disc.mesh.degrees)),
        "variables": int(planner.transcription.n_vars),
        "constraint_rows": int(rows),
        "samples": int(len(planner.disc.sample_t)),
    }


#: The parts of one whole :meth:`~cvxavoid.convex.planner.Planner.solve` call that
#: :func:`call_parts` times, in the order of the call, and what each one times. They are
#: exclusive (a part's time excludes the parts it calls) and add up to the wall time of the call.
CALL_PARTS = {
    "analysis": "the encounter analysis: keep-out windows, conflicts (encounter.analysis.analyze)",
    "resolve_check": "whether the planner's mesh and samples resolve the encounter "
                     "(Planner._resolving, Planner._too_coarse; a relaxation QP it solves is "
                     "booked as qp_wrapper and solver)",
    "rebuild": "copies of the planner on a fresh discretization or with samples added, their QP "
               "set-up included (Planner._on, Planner._with)",
    "bounds": "the keep-out bounds at the sample times per side assignment (Planner._bounds)",
    "lower_bounds": "the dual lower bounds of the side search (PointRelaxation.bound)",
    "search": "the rest of the side search: branch and bound over the sides, clearance checks "
              "(Planner._search)",
    "qp_wrapper": "the QP calls outside the solver's own time: parameter update, CVXPY's or "
                  "FastQP's work per solve, the active set's KKT check, fallbacks (ChannelQP.solve, "
                  "FastQP.solve)",
    "solver": "the QP solver's own reported time, over every QP of the call (Clarabel's "
              "solve_time; the fast path's active-set iterations)",
    "verify": "the independent continuous-time verification (Planner._verify: verify_plan)",
    "result": "the result: certificate, output sampling, PlanResult (Planner._result)",
    "other": "the rest of the wall time of the call: compatibility check, side choices, the "
             "solve loop's bookkeeping, mesh refinement decisions",
}

#: The functions and methods :func:`call_parts` wraps, per part of :data:`CALL_PARTS`, as
#: ``"module:qualified name"``; a method must be defined on that class itself. The one table of
#: them: a target that a refactoring renamed or removed makes :func:`call_parts` raise (its time
#: would otherwise show as ``other``). The ``qp_wrapper`` targets are QP calls: their reported
#: ``solver_time`` is booked as ``solver``.
CALL_TARGETS = {
    "analysis": ("cvxavoid.convex.planner:analyze",),
    "resolve_check": ("cvxavoid.convex.planner:Planner._resolving",
                      "cvxavoid.convex.planner:Planner._too_coarse"),
    "rebuild": ("cvxavoid.convex.planner:Planner._on", "cvxavoid.convex.planner:Planner._with"),
    "bounds": ("cvxavoid.convex.planner:Planner._bounds",),
    "lower_bounds": ("cvxavoid.convex.relaxation:PointRelaxation.bound",),
    "search": ("cvxavoid.convex.planner:Planner._search",),
    "qp_wrapper": ("cvxavoid.convex.problem:ChannelQP.solve",
                   "cvxavoid.convex.problem:ChannelQP.confirm_infeasible",
                   "cvxavoid.convex.fastpath:FastQP.solve"),
    "verify": ("cvxavoid.convex.planner:Planner._verify",),
    "result": ("cvxavoid.convex.planner:Planner._result",),
}


def call_targets() -> list[tuple[object, str, Callable, str]]:
    """The targets of :data:`CALL_TARGETS` resolved: ``(owner, attribute, function, part)`` per
    target, in the table's order.

    Raises
    ------
    LookupError
        If a part is not one of :data:`CALL_PARTS` or a target does not exist (a module, a
        class, or an attribute defined on that class or module itself), naming the target.
    """
    import pkgutil

    out = []
    for part, names in CALL_TARGETS.items():
        if part not in CALL_PARTS or part in ("solver", "other"):
            raise LookupError(f"CALL_TARGETS: {part!r} is not a timed part of CALL_PARTS")
        for name in names:
            module, _, qualname = name.partition(":")
            *path, attr = qualname.split(".")
            try:
                owner = pkgutil.resolve_name(f"{module}:{'.'.join(path)}")
            except (ImportError, AttributeError, ValueError) as e:
                raise LookupError(f"CALL_TARGETS[{part!r}]: {name}: {e}; update "
                                  "cvxavoid.bench.CALL_TARGETS") from e
            fn = vars(owner).get(attr)
            if not callable(fn):
                raise LookupError(f"CALL_TARGETS[{part!r}]: {name}: no {attr!r} defined on "
                                  f"{getattr(owner, '__name__', owner)} (renamed or removed?); update "
                                  "cvxavoid.bench.CALL_TARGETS")
            out.append((owner, attr, fn, part))
    return out


class CallParts:
    """Exclusive wall times of the parts of planner calls (:data:`CALL_PARTS`), accumulated
    while :func:`call_parts` is active; :meth:`take` returns and resets them."""

    def __init__(self) -> None:
        self._acc: dict[str, float] = {}
        self._stack: list[float] = []
        self._qp_depth = 0

    def wrap(self, part: str, fn: Callable, qp: bool = False) -> Callable:
        """``fn`` timed as ``part`` (exclusive of the wrapped calls it makes); for a QP call
        (``qp``) the outermost call's reported ``solver_time`` is booked as ``solver``."""

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self._stack.append(0.0)
            self._qp_depth += qp
            out = None
            t0 = time.perf_counter()
            try:
                out = fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                inner = self._stack.pop()
                self._qp_depth -= qp
                own = elapsed - inner
                if qp and self._qp_depth == 0:
                    # the outermost QP call's report covers a fallback's inner call (booked
                    # as qp_wrapper), so the subtraction is over the part, not this frame
                    solver = min(float(getattr(out, "solver_time", None) or 0.0), elapsed)
                    self._acc["solver"] = self._acc.get("solver", 0.0) + solver
                    own -= solver
                self._acc[part] = self._acc.get(part, 0.0) + own
                if self._stack:
                    self._stack[-1] += elapsed
            return out

        return timed

    def take(self, wall: float) -> dict[str, float]:
        """The parts since the last call, in :data:`CALL_PARTS` order, with ``other`` = ``wall``
        (the whole call's wall time) minus the rest; resets the accumulators."""
        acc, self._acc = self._acc, {}
        out = {k: acc.get(k, 0.0) for k in CALL_PARTS if k != "other"}
        out["other"] = wall - sum(out.values())
        return out

    def timed(self, fn: Callable, *args, **kwargs) -> tuple[object, float, dict[str, float]]:
        """``fn(*args, **kwargs)`` as one whole call: its result, its wall time and its parts
        (:meth:`take`, the accumulators cleared before the call). The one definition of the
        whole call's timing that every report uses."""
        self._acc = {}
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        wall = time.perf_counter() - t0
        return out, wall, self.take(wall)


def outside_solver_fraction(solver: float, wall: float) -> float:
    """The fraction of a whole call spent outside the QP solver: ``(wall - solver) / wall``.

    The one definition used by every report (``bench``, ``baselines``, their targets and
    README). ``solver`` is the solver's own reported time summed over *every* solver call made
    in the whole call (for the planner :func:`call_parts`' ``solver`` part: the side search's
    QPs and the resolve check's relaxation QP, not the result's ``timings["solver"]``, which
    counts the side search's QPs only), each call's report clipped to the wall time around that
    call (a solver's own clock can read a little more than the caller's). The result is
    clipped to ``[0, 1]`` in case the clipped sum still exceeds ``wall`` (separate clocks).

    Parameters
    ----------
    solver : float
        Solver's own time (s) in the call.
    wall : float
        Wall time (s) around the whole call; must be positive.

    Returns
    -------
    float
        In ``[0, 1]``.
    """
    if not wall > 0.0:
        raise ValueError(f"wall: must be positive, got {wall}")
    return min(max((wall - solver) / wall, 0.0), 1.0)


@contextlib.contextmanager
def call_parts():
    """Time the parts of every planner call made inside the ``with`` block.

    Wraps, for the duration of the block only, the functions and methods of
    :data:`CALL_TARGETS` (:func:`call_targets`: a target that does not exist raises
    ``LookupError`` before anything is wrapped). The wrappers add about a microsecond per
    wrapped call. Yields the :class:`CallParts`.
    """
    parts = CallParts()
    saved = []
    for owner, attr, fn, part in call_targets():
        saved.append((owner, attr, fn))
        setattr(owner, attr, parts.wrap(part, fn, qp=part == "qp_wrapper"))
    try:
        yield parts
    finally:
        for owner, attr, fn in reversed(saved):
            setattr(owner, attr, fn)


def _record(problem: Problem, method: Method, **kw) -> dict:
    rec = {
        "family": problem.family,
        "problem": problem.name,
        "label": problem.label,
        "method": method.name,
        "kind": method.kind,
        "solver": method.solver if method.kind in ("qp", "scp") else method.kind.upper(),
        "status": "not run",
        "build_s": None,
        "compile_s": None,
        "first_solve_s": None,
        "repeats": 0,
        "resolve": _stats([]),
        "search": _stats([]),
        "verify": _stats([]),
        "solver_time": _stats([]),
        "qp_solves_median": None,
        "cost": None,
        "reference_cost": None,
        "rel_ref": None,
        "min_separation": None,
        "safety_distance": problem.scenario.safety_distance,
        "certified": None,
        "encounter_costs": [],
        "encounter_status": [],
        "size": {},
        "note": "",
    }
    rec.update(kw)
    return rec


def _run_qp(problem: Problem, method: Method, encs: list[Scenario], repeats: int) -> tuple[dict, object]:
    from cvxavoid.convex.fastpath import FastQP
    from cvxavoid.convex.planner import Planner

    t0 = time.perf_counter()
    planner = Planner(problem.scenario, solver=method.solver, fast=method.fast or False,
                      qp_options=EXTRA_OPTIONS.get(method.solver))
    build = time.perf_counter() - t0
    compile_s = None
    if method.fast:
        # the fast path's set-up (canonical data, factorization) is its compile time, not build
        compile_s = planner.qp.compile_time
        build -= compile_s
    t0 = time.perf_counter()
    first = planner.solve()
    first_time = time.perf_counter() - t0
    if compile_s is None:
        compile_s = planner.qp.compile_time
    rows, walls, parts = [], [], []
    with call_parts() as timer:  # the whole call's wall time and its parts, solver over every QP
        for enc in encs[:repeats]:
            res, wall, booked = timer.timed(planner.solve, enc)
            walls.append(wall)
            parts.append(booked)
            rows.append(res)
    rec = _record(
        problem, method,
        status=_status(first),
        build_s=build,
        compile_s=compile_s,
        first_solve_s=first_time,
        repeats=len(rows),
        resolve=_stats(walls),
        search=_stats([r.solve_time for r in rows]),
        verify=_stats([p["verify"] for p in parts]),
        solver_time=_stats([p["solver"] for p in parts]),
        search_solver_time=_stats([r.timings.get("solver") for r in rows]),
        outside_solver=_stats([outside_solver_fraction(p["solver"], w)
                               for p, w in zip(parts, walls, strict=True) if w > 0]),
        parts={k: _stats([p[k] for p in parts]) for k in CALL_PARTS},
        rebuilds=int(sum(bool(r.timings.get("rebuilds")) for r in rows)),
        qp_solves_median=statistics.median(r.timings.get("qp_solves", 0) for r in rows) if rows else None,
        cost=first.cost,
        min_separation=first.min_separation,
        certified=bool(first.certificate.get("certified"))
        and all(r.certificate.get("certified") for r in rows),
        encounter_costs=[first.cost] + [r.cost for r in rows],
        encounter_status=[_status(first)] + [_status(r) for r in rows],
        encounter_sides=[first.side] + [r.side for r in rows],
        size=_size(planner),
        first_solver_time=first.timings.get("solver"),
    )  # fmt: skip
    bad = [s for s in rec["encounter_status"][1:] if s != "optimal"]
    if bad:
        rec["note"] = f"{len(bad)} re-solve(s) not optimal: {sorted(set(bad))}"
    if isinstance(planner.qp, FastQP):
        st = planner.qp.stats
        rec["fast_stats"] = {"solves": st.solves, "fallbacks": st.fallbacks, "iterations": st.iterations,
                             "fallback_reasons": st.fallback_reasons}
        if st.fallbacks:
            rec["note"] = (rec["note"] + "; " if rec["note"] else "") + f"{st.fallbacks} fallback(s)"
    return rec, planner


def _run_ipopt(problem: Problem, method: Method, planner, encs: list[Scenario]) -> dict:
    from cvxavoid.evidence.nlp import NLPProblem, casadi_available

    if not casadi_available():
        return _record(problem, method, status="skipped", note="CasADi is not installed")
    walls, owns, costs, stats_ = [], [], [], []
    build = first_time = None
    for i, enc in enumerate([problem.scenario] + list(encs)):
        t0 = time.perf_counter()
        nlp = NLPProblem(planner, enc)
        t_init = time.perf_counter() - t0
        t0 = time.perf_counter()
        nlp.solve_ipopt()  # builds the CasADi function, then solves
        t_first = time.perf_counter() - t0
        sol = nlp.solve_ipopt()
        ok = sol.status == "optimal" and sol.feasible
        if i == 0:
            build, first_time = t_init + max(t_first - sol.wall_time, 0.0), sol.wall_time
        else:
            walls.append(sol.wall_time)
            owns.append(sol.solver_time)
        costs.append(sol.cost if ok else float("nan"))
        stats_.append("optimal" if ok else f"{sol.status}{'' if sol.feasible else ', infeasible point'}")
    rec = _record(
        problem, method,
        status=stats_[0],
        build_s=build,
        first_solve_s=first_time,
        repeats=len(walls),
        resolve=_stats(walls),
        search=_stats(walls),
        solver_time=_stats(owns),
        cost=costs[0],
        encounter_costs=costs,
        encounter_status=stats_,
        size=_size(planner),
    )  # fmt: skip
    return rec


def _run_slsqp(problem: Problem, method: Method, planner, repeats: int) -> dict:
    from cvxavoid.evidence.nlp import NLPProblem

    t0 = time.perf_counter()
    nlp = NLPProblem(planner, problem.scenario)
    first = nlp.solve_scipy()  # builds the null-space basis (dense SVD), then solves
    total = time.perf_counter() - t0
    walls = [nlp.solve_scipy().wall_time for _ in range(repeats)]
    ok = first.status == "optimal" and first.feasible
    return _record(
        problem, method,
        status="optimal" if ok else f"{first.status}{'' if first.feasible else ', infeasible point'}",
        build_s=total - first.wall_time,
        first_solve_s=first.wall_time,
        repeats=len(walls),
        resolve=_stats(walls),
        search=_stats(walls),
        solver_time=_stats(walls),
        cost=first.cost if ok else None,
        encounter_costs=[first.cost if ok else float("nan")],
        encounter_status=["optimal" if ok else first.status],
        size=_size(planner),
        note="re-solves of the base encounter from the route (SLSQP keeps no state between calls)",
    )  # fmt: skip


def _run_free(problem: Problem, method: Method, scp_result=None) -> tuple[dict, object]:
    from cvxavoid.free.scp import solve_free

    if method.kind == "scp":
        t0 = time.perf_counter()
        res = solve_free(problem.scenario, solver=method.solver)
        wall = time.perf_counter() - t0
        rec = _record(
            problem, method,
            status=_status(res),
            first_solve_s=wall,
            build_s=res.timings.get("build"),
            solver_time=_stats([res.timings.get("solver")]),
            qp_solves_median=res.timings.get("qp_solves"),
            cost=res.cost,
            min_separation=res.min_separation,
            certified=False,
            encounter_costs=[res.cost],
            encounter_status=[_status(res)],
            note=f"SCP from every one-sided plan, {res.timings.get('qp_solves')} QPs; local, not certified",
        )  # fmt: skip
        if res.problem is not None:
            rec["size"] = {"variables": int(sum(tr.n_vars for tr in res.problem.transcriptions.values())),
                           "samples": int(len(res.problem.sample_t))}
        return rec, res
    from cvxavoid.evidence.nlp import FreeNLP, casadi_available

    if not casadi_available():
        return _record(problem, method, status="skipped", note="CasADi is not installed"), None
    if scp_result is None or scp_result.problem is None:
        return _record(problem, method, status="skipped", note="no SCP discretization to compare on"), None
    t0 = time.perf_counter()
    nlp = FreeNLP(scp_result.problem)
    nlp.solve_ipopt()
    total = time.perf_counter() - t0
    sol = nlp.solve_ipopt()
    ok = sol.status == "optimal" and sol.feasible
    ref = scp_result.cost
    note = "IPOPT from the planned route on the SCP's discretization"
    if ok and math.isfinite(ref):
        note += f"; cost / SCP cost = {sol.cost / ref:.4f}"
    return _record(
        problem, method,
        status="optimal" if ok else sol.status,
        build_s=max(total - 2 * sol.wall_time, 0.0),
        first_solve_s=sol.wall_time,
        solver_time=_stats([sol.solver_time]),
        cost=sol.cost if ok else None,
        encounter_costs=[sol.cost if ok else float("nan")],
        encounter_status=["optimal" if ok else sol.status],
        note=note,
    ), None  # fmt: skip


_REFERENCE_CACHE: dict[str, tuple] = {}


def _reference(sc: Scenario) -> tuple[float | None, float, str]:
    """Fine-grid reference cost (cached per physical encounter), its time and status."""
    from cvxavoid.evidence.reference import reference_solve

    data = sc.to_dict()
    data.pop("discretization", None)
    data.pop("name", None)
    data.pop("description", None)
    key = json.dumps(jsonable(data), sort_keys=True)
    if key not in _REFERENCE_CACHE:
        t0 = time.perf_counter()
        try:
            ref = reference_solve(sc)
            out = (ref.cost if ref.status == "optimal" else None, ref.status)
        except Exception as exc:  # noqa: BLE001 - a failed reference is reported, not fatal
            out = (None, f"error: {exc}")
        _REFERENCE_CACHE[key] = (out[0], time.perf_counter() - t0, out[1])
    return _REFERENCE_CACHE[key]


def _error_record(problem: Problem, method: Method, exc: BaseException) -> dict:
    msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
    return _record(problem, method, status="error", note=msg)


def _run_problem(problem: Problem, quick: bool, n_enc: int, seed: int, log: Callable[[str], None]) -> list:
    from cvxavoid.convex.planner import Planner

    records: list[dict] = []
    methods = [
        m for m in problem.methods
        if (m.quick or not quick) and m.name not in problem.skip
        and (m.only is None or problem.label in m.only)
    ]
    if problem.family == "free":
        scp_res = None
        for m in methods:
            log(f"  {problem.name}: {m.name}")
            try:
                rec, res = _run_free(problem, m, scp_res)
                if m.kind == "scp" and scp_res is None and res is not None:
                    scp_res = res
            except Exception as exc:  # noqa: BLE001 - every failure becomes a row
                rec = _error_record(problem, m, exc)
            records.append(rec)
        return records
    ref_cost, ref_time, ref_status = _reference(problem.scenario)
    try:
        probe = Planner(problem.scenario)
        encs = perturbed_encounters(problem.scenario, n_enc, seed, probe)
    except Exception as exc:  # noqa: BLE001
        return [_error_record(problem, m, exc) for m in methods]
    clar_planner = None
    for m in methods:
        reps = m.repeats[0 if quick else 1]
        reps = len(encs) if reps < 0 else min(reps, len(encs))
        log(f"  {problem.name}: {m.name} ({reps} re-solves)")
        try:
            if m.kind == "qp":
                rec, planner = _run_qp(problem, m, encs, reps)
                if m.name == "clarabel":
                    clar_planner = planner
            elif m.kind == "ipopt":
                base = clar_planner or Planner(problem.scenario)
                rec = _run_ipopt(problem, m, base, encs[:reps])
            else:
                rec = _run_slsqp(problem, m, clar_planner or Planner(problem.scenario), reps)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a row
            log("    " + traceback.format_exc().strip().splitlines()[-1])
            rec = _error_record(problem, m, exc)
        rec["reference_cost"], rec["reference_status"] = ref_cost, ref_status
        if ref_cost and rec["cost"] is not None and math.isfinite(rec["cost"]):
            rec["rel_ref"] = rec["cost"] / ref_cost - 1.0
        records.append(rec)
    for rec in records:
        rec["reference_time_s"] = ref_time
    return records


def _nlp_checks(records: list[dict]) -> None:
    """Compare every NLP run with the certified cost of the same encounter, in place.

    The certified cost is the fast path's (exact active set, KKT-checked) where it is
    ``optimal``, else Clarabel's (whose absolute gap tolerance, 1e-9 in scaled units, is a
    relative error of up to ~1e-6 on encounters with a tiny scaled cost). Sets
    ``ipopt_below_certified`` (cost below it by more than ``BELOW_RTOL``: impossible for a
    feasible point, up to the NLP's own constraint tolerance), ``ipopt_max_undercut`` (largest
    relative amount below it) and ``ipopt_worse_local`` (above it by more than 1e-4: a worse
    local optimum).
    """
    by_problem: dict[str, dict[str, dict]] = {}
    for r in records:
        by_problem.setdefault(r["problem"], {})[r["method"]] = r
    for recs in by_problem.values():
        clar, fast = recs.get("clarabel"), recs.get("fast")
        if clar is None:
            continue
        ref = []
        for i, (c, sc) in enumerate(zip(clar["encounter_costs"], clar["encounter_status"], strict=False)):
            exact = fast is not None and i < len(fast["encounter_status"])
            if exact and fast["encounter_status"][i] == "optimal":
                ref.append(fast["encounter_costs"][i])
            else:
                ref.append(c if sc == "optimal" else None)
        for r in recs.values():
            if r["kind"] not in ("ipopt", "slsqp"):
                continue
            below = worse = 0
            undercut = 0.0
            for i, (c, st_) in enumerate(zip(r["encounter_costs"], r["encounter_status"], strict=False)):
                q = ref[i] if i < len(ref) else None
                if st_ != "optimal" or q is None or c is None or not q > 0:
                    continue
                undercut = max(undercut, 1.0 - c / q)
                below += c < q * (1 - BELOW_RTOL)
                worse += c > q * (1 + 1e-4)
            notes = []
            if worse:
                notes.append(f"{worse} of {len(r['encounter_costs'])} in a worse local optimum")
            if below:
                notes.append(f"{below} BELOW the certified cost")
            r.update(ipopt_below_certified=below, ipopt_worse_local=worse, ipopt_max_undercut=undercut,
                     check_note="; ".join(notes))


def _agreement(records: list[dict]) -> list[dict]:
    """Per problem and method: largest relative cost difference to Clarabel over the encounters
    both solved (status ``optimal``: certified and verified; ``ok`` judges QP methods by it),
    and over those where both merely returned an optimum (``max_rel_diff_any``, which includes
    uncertified and unverified results)."""
    out = []
    by_problem: dict[str, dict[str, dict]] = {}
    for r in records:
        by_problem.setdefault(r["problem"], {})[r["method"]] = r
    for prob, recs in by_problem.items():
        base = recs.get("clarabel")
        if base is None:
            continue
        for name, r in recs.items():
            if name == "clarabel" or r["kind"] not in ("qp", "ipopt", "slsqp"):
                continue
            strict, loose = [], []
            for i, (a, b) in enumerate(zip(base["encounter_costs"], r["encounter_costs"], strict=False)):
                sa = base["encounter_status"][i]
                sb = r["encounter_status"][i] if i < len(r["encounter_status"]) else ""
                if a is None or b is None or not a > 0:
                    continue
                if sa.startswith("optimal") and sb.startswith("optimal"):
                    loose.append(abs(b / a - 1.0))
                    if sa == "optimal" and sb == "optimal":
                        strict.append(abs(b / a - 1.0))
            worst = max(strict) if strict else None
            out.append({
                "problem": prob,
                "method": name,
                "compared": len(strict),
                "max_rel_diff": worst,
                "compared_any": len(loose),
                "max_rel_diff_any": max(loose) if loose else None,
                # a local NLP may stop in a worse local optimum: only QP solvers must agree
                "ok": None if worst is None or r["kind"] != "qp" else bool(worst <= AGREEMENT_RTOL),
            })  # fmt: skip
    return out


def _headline(records: list[dict]) -> dict:
    """The headline numbers on Simulation I at the default accuracy (see the module docs)."""
    recs = {r["method"]: r for r in records if r["family"] == "sim1-multi" and r["label"] == "default"}
    fast, ipopt, clar = recs.get("fast"), recs.get("ipopt"), recs.get("clarabel")
    out: dict = {"problem": "sim1 default"}
    if fast is None:
        return out
    search = fast["search"]["median"]
    e2e = fast["resolve"]["median"]
    solver = fast["solver_time"]["median"]  # every QP of the whole call (call_parts)
    search_solver = fast.get("search_solver_time", {}).get("median")  # the side search's QPs
    ip = ipopt["resolve"]["median"] if ipopt and ipopt["status"] == "optimal" else None
    out.update(
        resolve_median_s=search,
        resolve_spread_s=[fast["search"]["min"], fast["search"]["max"]],
        solver_time_median_s=solver,
        search_solver_time_median_s=search_solver,
        ipopt_median_s=ip,
        speedup_vs_ipopt=(ip / search) if ip and search else None,
        # the certified re-solve over the solver's own time of the same QPs (the search's)
        overhead_ratio=(search / search_solver) if search and search_solver else None,
        resolve_verified_median_s=e2e,
        verify_median_s=fast["verify"]["median"],
        outside_solver_median=fast.get("outside_solver", {}).get("median"),
        rebuilds=fast.get("rebuilds"),
        speedup_vs_ipopt_verified=(ip / e2e) if ip and e2e else None,
        plain_resolve_median_s=clar["search"]["median"] if clar else None,
        plain_resolve_verified_median_s=clar["resolve"]["median"] if clar else None,
        clarabel_solver_time_median_s=clar["solver_time"]["median"] if clar else None,
        clarabel_search_solver_time_median_s=(clar.get("search_solver_time", {}).get("median")
                                              if clar else None),
        speedup_vs_plain=(clar["search"]["median"] / search) if clar and search else None,
        ipopt_own_median_s=ipopt["solver_time"]["median"] if ipopt else None,
        ipopt_never_below_certified=(ipopt.get("ipopt_below_certified") == 0) if ipopt else None,
        ipopt_max_undercut=ipopt.get("ipopt_max_undercut") if ipopt else None,
        ipopt_worse_local=ipopt.get("ipopt_worse_local") if ipopt else None,
        encounters=fast["repeats"],
        qp_solves_median=fast["qp_solves_median"],
        definitions=(
            "resolve = certified two-sided re-solve of a new encounter on the built mesh (keep-out "
            "bounds, branch and bound over sides with dual lower bounds, QPs); resolve_verified adds "
            "the independent continuous-time verification and the result assembly; solver = the QP "
            "solver's own time over every QP of the whole call (call_parts, the resolve check's "
            "relaxation QP included); search_solver = the solver's own time of the side search's "
            "QPs (timings['solver']); overhead_ratio = resolve / search_solver (the same QPs); "
            "outside_solver = median of outside_solver_fraction(solver, resolve_verified) per call; "
            "ipopt = one CasADi+IPOPT call on the same "
            "discretized nonconvex problem from the planned route, same encounters; medians"
        ),
    )  # fmt: skip
    return out


def run(
    quick: bool = False,
    encounters: int | None = None,
    seed: int = 0,
    families: Sequence[str] | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run the benchmark and return the report.

    Parameters
    ----------
    quick : bool
        Few problems and re-solves, slow solvers once (under a minute on 2 cores).
    encounters : int, optional
        New encounters of the headline problem (default 5 quick, 21 full); the other problems
        get 2 (quick) or 5 (full), at most as many.
    seed : int
        Seed of the random encounters and perturbations.
    families : sequence of str, optional
        Restrict to these families.
    log : callable, optional
        Progress messages (default: stderr).

    Returns
    -------
    dict
        ``machine``, ``options``, ``records`` (one per problem and method), ``agreement``,
        ``headline``, ``notes``, ``elapsed_s``.
    """
    from cvxavoid.convex import fastpath

    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    t_start = time.perf_counter()
    n_enc = encounters if encounters is not None else (5 if quick else 21)
    notes = []
    t0 = time.perf_counter()
    compiled = fastpath.warm_up()
    jit = time.perf_counter() - t0
    if not compiled:
        notes.append("Numba is not installed: the fast path's active-set iterations ran in NumPy "
                     "(about 2-3x slower); pip install 'cvxavoid[bench]'")
    try:
        import cvxavoid.free.scp  # noqa: F401
    except Exception as exc:  # noqa: BLE001
        scp_ok = False
        notes.append(f"free (SCP) family skipped: cvxavoid.free.scp does not import ({exc})")
    else:
        scp_ok = True
    probs = problems(quick, seed)
    if families:
        probs = [p for p in probs if p.family in families]
    if not scp_ok:
        probs = [p for p in probs if p.family != "free"]
    records = []
    for prob in probs:
        log(f"[{time.perf_counter() - t_start:6.1f} s] {prob.name}")
        n = n_enc if prob.headline else min(n_enc, 2 if quick else 5)
        records.extend(_run_problem(prob, quick, n, seed, log))
    if quick:
        notes.append("quick mode: OSQP and SCS solve the base encounter only; HiGHS, SLSQP and the "
                     "direct-API backends (fast-clarabel, fast-osqp) run in full mode only")
    report = {
        "machine": machine(),
        "options": {"quick": quick, "encounters": n_enc, "seed": seed, "families": list(families or []),
                    "extra_solver_options": EXTRA_OPTIONS, "fast_path_compiled": compiled,
                    "jit_warm_up_s": jit},
        "records": records,
        "notes": notes,
        "elapsed_s": time.perf_counter() - t_start,
    }
    return summarize(jsonable(report))


def summarize(report: dict) -> dict:
    """Add the derived parts (NLP checks, ``agreement``, ``headline``) to a report's records
    (in place; also re-derives them for a stored report). Returns the report."""
    _nlp_checks(report["records"])
    report["agreement"] = _agreement(report["records"])
    report["headline"] = _headline(report["records"])
    return jsonable(report)


# ---------------------------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------------------------
def _ms(x) -> str:
    if x is None:
        return "-"
    if x >= 10:
        return f"{x:.1f} s"
    return f"{1e3 * x:.3g} ms" if x < 1 else f"{x:.2f} s"


def _num(x, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def markdown_table(report: dict) -> str:
    """The records as one markdown table (failures included)."""
    head = ("| family | problem | method | vars | status | build | first solve | re-solve median [min, max] "
            "| certified solve | solver's own | QPs | cost | vs reference | min sep. / r | n |")
    lines = [head, "|" + "---|" * 15]
    for r in report["records"]:
        res, srch = r["resolve"], r["search"]
        spread = f"{_ms(res['median'])} [{_ms(res['min'])}, {_ms(res['max'])}]" if res["median"] else "-"
        sep = "-" if r["min_separation"] is None else f"{r['min_separation']:.4f} / {r['safety_distance']:g}"
        note = "; ".join(n for n in (r.get("note"), r.get("check_note")) if n)
        status = r["status"] + (f" ({note})" if note else "")
        lines.append(
            f"| {r['family']} | {r['problem']} | {r['method']} | {r['size'].get('variables', '-')} "
            f"| {status} "
            f"| {_ms(r['build_s'])} | {_ms(r['first_solve_s'])} | {spread} | {_ms(srch['median'])} "
            f"| {_ms(r['solver_time']['median'])} | {_num(r['qp_solves_median'], 'g')} "
            f"| {_num(r['cost'], '.6g')} | {_num(r['rel_ref'], '+.1e')} | {sep} | {r['repeats']} |"
        )
    return "\n".join(lines)


def headline_table(report: dict) -> str:
    """The headline as a small markdown table."""
    h = report["headline"]

    def x(v):
        return "-" if v is None else f"{v:.1f}x"

    rows = [
        ("fast path: certified two-sided re-solve (median)", _ms(h.get("resolve_median_s"))),
        ("  of which the QP solver's own time (its QPs: timings[\"solver\"])",
         _ms(h.get("search_solver_time_median_s"))),
        ("  overhead ratio (re-solve / its QPs' solver time)", _num(h.get("overhead_ratio"), ".2f")),
        ("fast path incl. verification and result", _ms(h.get("resolve_verified_median_s"))),
        ("  QP solver's own time, every QP of the call (call_parts)", _ms(h.get("solver_time_median_s"))),
        ("  of which verification", _ms(h.get("verify_median_s"))),
        ("  outside the QP solver (1 - solver / whole call)", _num(h.get("outside_solver_median"), ".0%")),
        ("  re-solves on a rebuilt copy (fresh samples or mesh)", str(h.get("rebuilds"))),
        ("plain CVXPY + Clarabel: certified re-solve", _ms(h.get("plain_resolve_median_s"))),
        ("  Clarabel's own time (its QPs: timings[\"solver\"])",
         _ms(h.get("clarabel_search_solver_time_median_s"))),
        ("CasADi + IPOPT, same discretized nonconvex problem", _ms(h.get("ipopt_median_s"))),
        ("speed-up vs IPOPT (certified re-solve)", x(h.get("speedup_vs_ipopt"))),
        ("speed-up vs IPOPT (incl. verification)", x(h.get("speedup_vs_ipopt_verified"))),
        ("speed-up vs the plain CVXPY path", x(h.get("speedup_vs_plain"))),
        ("IPOPT never below the certified cost", str(h.get("ipopt_never_below_certified"))),
    ]
    return "\n".join(["| Simulation I, default mesh | median |", "|---|---|"]
                     + [f"| {a} | {b} |" for a, b in rows])


_CSV_FIELDS = [
    "family", "problem", "label", "method", "kind", "solver", "status", "variables", "constraint_rows",
    "samples", "build_s", "compile_s", "first_solve_s", "repeats", "resolve_median_s", "resolve_min_s",
    "resolve_max_s", "resolve_q1_s", "resolve_q3_s", "search_median_s", "verify_median_s",
    "solver_time_median_s", "qp_solves_median", "cost", "reference_cost", "rel_ref", "min_separation",
    "safety_distance", "certified", "note",
]


def _csv_row(r: dict) -> dict:
    row = {k: r.get(k) for k in _CSV_FIELDS if k in r}
    for k in ("variables", "constraint_rows", "samples"):
        row[k] = r["size"].get(k)
    for k in ("median", "min", "max", "q1", "q3"):
        row[f"resolve_{k}_s"] = r["resolve"][k]
    row["search_median_s"] = r["search"]["median"]
    row["verify_median_s"] = r["verify"]["median"]
    row["solver_time_median_s"] = r["solver_time"]["median"]
    return row


def plot_report(report: dict, directory: str) -> list[str]:
    """Two figures in ``directory``: re-solve time against problem size (log-log) and accuracy
    against time (Pareto front). Returns the file paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(directory, exist_ok=True)
    recs = [r for r in report["records"] if r["family"].startswith("sim1") and r["kind"] != "scp"
            and r["search"]["median"]]
    methods = sorted({r["method"] for r in recs})
    colors = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(methods)}
    paths = []
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    for method in methods:
        for fam, marker, ls in (("sim1-single", "o", "--"), ("sim1-multi", "s", "-")):
            pts = sorted(
                (r["size"]["variables"], r["search"]["median"])
                for r in recs
                if r["method"] == method and r["family"] == fam and r["size"].get("variables")
            )
            if pts:
                ax.loglog(*zip(*pts, strict=True), marker=marker, ls=ls, color=colors[method],
                          label=method if fam == "sim1-multi" or method not in
                          {r["method"] for r in recs if r["family"] == "sim1-multi"} else None)
    ax.plot([], [], "k--o", label="single interval, N = 11..81")
    ax.plot([], [], "k-s", label="multi-interval meshes")
    paths.append(_finish_plot(fig, ax, "QP variables", "certified re-solve time (s), median",
                              "Simulation I: time against problem size",
                              os.path.join(directory, "time_vs_size.png")))

    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    pts = []
    for r in recs:
        t = r["search"]["median"]
        if r["rel_ref"] is None or r["status"] != "optimal":
            continue
        err = max(abs(r["rel_ref"]), 1e-7)
        pts.append((t, err, r["method"], r["label"]))
    for method in sorted({p[2] for p in pts}):
        sel = [p for p in pts if p[2] == method]
        ax.loglog([p[0] for p in sel], [p[1] for p in sel], "o", color=colors[method], label=method,
                  alpha=0.8)
    front, best = [], math.inf
    for p in sorted(pts):
        if p[1] < best:
            front.append(p)
            best = p[1]
    if front:
        ax.loglog([p[0] for p in front], [p[1] for p in front], "k-", lw=1, label="Pareto front")
        for p in front:
            ax.annotate(f"{p[2]} {p[3]}", (p[0], p[1]), fontsize=6, xytext=(3, 3), textcoords="offset points")
    paths.append(_finish_plot(fig, ax, "time (s): certified re-solve median", "|cost / reference - 1|",
                              "Simulation I: accuracy against time (certified, verified optimal runs)",
                              os.path.join(directory, "accuracy_vs_time.png")))
    return paths


def _finish_plot(fig, ax, xlabel: str, ylabel: str, title: str, path: str) -> str:
    """Labels, grid and legend of a report figure; save it atomically and close it."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=120), binary=True)
    plt.close(fig)
    return path


def _atomic_write(path: str, write: Callable) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic_write(path, write)


def write_outputs(report: dict, json_path: str | None = None, csv_path: str | None = None,
                  plots: str | None = None, markdown: str | None = None) -> list[str]:
    """Write the report as JSON, CSV, markdown and plots (whichever paths are given)."""
    written = []
    if json_path:
        _atomic_write(json_path, lambda fh: json.dump(report, fh, indent=1))
        written.append(json_path)
    if csv_path:

        def w(fh):
            writer = csv.DictWriter(fh, fieldnames=_CSV_FIELDS)
            writer.writeheader()
            for r in report["records"]:
                writer.writerow(_csv_row(r))

        _atomic_write(csv_path, w)
        written.append(csv_path)
    if markdown:
        _atomic_write(markdown, lambda fh: fh.write(render_markdown(report)))
        written.append(markdown)
    if plots:
        written.extend(plot_report(report, plots))
    return written


def render_markdown(report: dict) -> str:
    """Headline, full table, agreement and notes as one markdown document."""
    m = report["machine"]
    worst: dict = {}
    for a in report["agreement"]:
        w = worst.setdefault(a["method"], [None, None, 0, 0])
        for i, key in ((0, "max_rel_diff"), (1, "max_rel_diff_any")):
            if a[key] is not None:
                w[i] = a[key] if w[i] is None else max(w[i], a[key])
        w[2] += a["compared"]
        w[3] += a["compared_any"]
    lines = [
        "## Headline", "", headline_table(report), "",
        "## All runs", "", markdown_table(report), "",
        "## Agreement with Clarabel", "",
        "Largest relative cost difference over all problems and encounters; *solved* = both "
        "certified and verified optimal, *any* = both returned an optimum (also uncertified: a "
        "side's QP failed, or unverified). For the local NLP solvers (ipopt, slsqp) a large value "
        "is a worse local optimum, not a disagreement of solvers.", "",
        "| method | solved: worst | compared | any: worst | compared |", "|---|---|---|---|---|",
    ]
    lines += [f"| {k} | {_num(v[0], '.1e')} | {v[2]} | {_num(v[1], '.1e')} | {v[3]} |"
              for k, v in sorted(worst.items())]
    lines += ["", "## Machine", "", "```", json.dumps(m, indent=1), "```", ""]
    if report["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in report["notes"]] + [""]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``[--quick] [--json PATH] [--csv PATH] [--plots DIR] [--markdown PATH]``."""
    ap = argparse.ArgumentParser(
        prog="cvxavoid bench",
        description="Benchmark QP solvers, the parametric re-solve path, the fast path and NLP references.",
    )
    ap.add_argument("--quick", action="store_true", help="few problems, under a minute on 2 cores")
    ap.add_argument("--json", metavar="PATH", help="write the full report as JSON")
    ap.add_argument("--csv", metavar="PATH", help="write one row per problem and method")
    ap.add_argument("--plots", metavar="DIR", help="write time_vs_size.png and accuracy_vs_time.png")
    ap.add_argument("--markdown", metavar="PATH", help="write headline, table and notes as markdown")
    ap.add_argument("--encounters", type=int, help="new encounters per problem (default 5 quick, 21 full)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--family", action="append", choices=["sim1-single", "sim1-multi", "random", "free"],
                    help="only this family (repeatable)")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    log = (lambda s: None) if args.quiet else None
    report = run(args.quick, args.encounters, args.seed, args.family, log)
    print(render_markdown(report))
    write_outputs(report, args.json, args.csv, args.plots, args.markdown)
    return 0
