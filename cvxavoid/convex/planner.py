"""The one-sided planner: transcription -> convex problem -> certified side search -> verify -> result.

:class:`Planner` splits the pipeline at the natural seam: the constructor does everything that
depends only on the vehicle, the options and the mesh (build the LG transcription, canonicalize
the DPP QP); :meth:`Planner.solve` does what depends on the encounter (keep-out bounds,
certified side search, verification), so a new encounter on the same mesh re-solves without
re-canonicalization. :func:`cvxavoid.plan` is the whole pipeline in one call.

Stages and where they live:

========================  ====================================================
parse                     :mod:`cvxavoid.scenario`
geometry / conflict       :mod:`cvxavoid.encounter`
mesh and sample times     :mod:`cvxavoid.transcription.discretization`
transcription, scaling    :mod:`cvxavoid.transcription`
convex problem            :mod:`cvxavoid.convex.problem`, :mod:`cvxavoid.convex.bounds`
side search               :mod:`cvxavoid.convex.sides`, :mod:`cvxavoid.convex.relaxation`
verification              :mod:`cvxavoid.verification`
result                    :mod:`cvxavoid.result`
========================  ====================================================
"""

from __future__ import annotations

import copy
import functools
import math
import operator
import time
from collections.abc import Mapping
from dataclasses import fields

import numpy as np

from cvxavoid.convex.bounds import SampledKeepOuts
from cvxavoid.convex.bounds import warm_up as warm_bounds
from cvxavoid.convex.problem import UNBOUNDED, ChannelQP, QPSolution, constant_bounds
from cvxavoid.convex.relaxation import PointRelaxation
from cvxavoid.convex.sides import SideSearch, search_sides
from cvxavoid.encounter.analysis import Encounter, analyze
from cvxavoid.encounter.geometry import SIDE_NAMES, SIDE_SIGN
from cvxavoid.exceptions import ProblemError
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario
from cvxavoid.status import INFEASIBLE, INFEASIBLE_INACCURATE, NOT_CONVERGED, OPTIMAL, SOLVER_ERROR
from cvxavoid.transcription.collocation import Transcription
from cvxavoid.transcription.discretization import (
    Discretization,
    discretize,
    keepout_samples,
    resolution,
    time_scales,
)
from cvxavoid.transcription.error import refine_mesh
from cvxavoid.transcription.model import CHANNEL_AXIS, ChannelModel, channel_model
from cvxavoid.transcription.scaling import ChannelScaling, channel_scaling
from cvxavoid.transcription.trajectory import ChannelTrajectory
from cvxavoid.transcription.trajectory import warm_up as warm_sampling
from cvxavoid.verification.verify import SEPARATION_RTOL, dip_times, verify_plan

__all__ = ["Planner", "resolve_maneuver", "ENCOUNTER_FIELDS", "FIXED_FIELDS"]

#: The fields of a Scenario in which the encounters a Planner re-solves may differ; every other
#: field but the discretization (the resolve check's) must equal the planner's
#: (:meth:`Planner._check_compatible`; the fleet's class planners share this rule).
ENCOUNTER_FIELDS = ("own", "intruders", "side", "name")
#: The fields a re-solved scenario must share, derived from the dataclass (a field added to
#: Scenario is checked until it is listed in ENCOUNTER_FIELDS), the maneuver last (its message).
FIXED_FIELDS = tuple(
    f.name for f in fields(Scenario) if f.name not in (*ENCOUNTER_FIELDS, "discretization", "maneuver")
) + ("maneuver",)
_fixed = operator.attrgetter(*FIXED_FIELDS)

#: Output samples of the trajectory in a result.
OUTPUT_SAMPLES = 1201
#: Rounds of adding sample times where the continuous-time check finds a dip.
MAX_REFINEMENTS = 3
#: Rounds of hp mesh refinement (a posteriori error above the discretization's mesh_tolerance).
MAX_MESH_ROUNDS = 4
#: With Bernstein-bounded inputs, the relative tolerance of the input and attitude limits in
#: the verification (which bounds each segment's polynomial, no grid).
LIMIT_RTOL = 1e-3
#: A re-solve re-samples the windows as a fresh plan would (and searches again) when it costs
#: more than RESOLVE_RTOL relative above the relaxation that gives the planner's rows the
#: bounds of a finer sampling (:meth:`Planner._too_coarse`), a lower bound on what that
#: sampling could reach: a re-solve kept on the planner's samples costs at most RESOLVE_RTOL
#: more than on a sampling at least as fine as a fresh plan's. (A test on the compensation alone,
#: 2e-4 of the deviation, missed a plan whose cost is dominated by reaching a window's edge
#: with saturated inputs: 2.1e-3 costlier than a fresh plan. The relaxation measured 3e-5 to
#: 4.6e-4 on the 21 shifted Simulation I encounters of benchmarks/bench_core.py, and the
#: re-sampled plans gained what it said.)
RESOLVE_RTOL = 5e-4
#: A re-solve keeps the planner's mesh when the fresh mesh's fine region exceeds the planner's
#: by at most FINE_SLACK fine segments at either end.
FINE_SLACK = 2
#: Solver that re-solves a side whose QP failed with another solver.
FALLBACK_SOLVER = "CLARABEL"
#: A solution keeps clear of a keep-out it was not asked to when it is outside the keep-out
#: interval at every sample up to this fraction of the safety distance (the QP's own
#: feasibility tolerance is ~1e-9 in these units).
CLEAR_RTOL = 1e-9
#: A re-sampling round adds sample times where the separation is below r (1 - DIP_RTOL): a
#: tenth of the verification's tolerance, so that a refined plan passes it with margin.
DIP_RTOL = SEPARATION_RTOL / 10
#: Values of the ``fast`` option: the :mod:`cvxavoid.convex.fastpath` method of each.
FAST_METHODS = {True: "active_set", "active_set": "active_set", "clarabel": "clarabel", "osqp": "osqp"}


@functools.cache  # once per process: a planner's copies (Planner._with, _on) build again
def _warm_active_set() -> bool:
    """:func:`cvxavoid.convex.fastpath.warm_up`: the active-set kernels compiled (or loaded)
    when the first fast planner is built, not in its first solve."""
    from cvxavoid.convex.fastpath import warm_up

    return warm_up()


def resolve_maneuver(scenario: Scenario, maneuver: str | None, side: str | None) -> Scenario:
    """``scenario`` with its maneuver / side overridden, re-validated as a file would be."""
    changes = {}
    if maneuver is not None:
        changes["maneuver"] = maneuver
    if side is not None:
        changes["side"] = side
    if not changes:
        return scenario
    # re-validate through the loader so overrides get the same clear errors as files
    data = scenario.to_dict() | changes
    if "maneuver" in changes and "side" not in changes and not isinstance(scenario.side, str):
        data["side"] = "auto"
    return Scenario.from_dict(data, name=scenario.name)


def _choices(scenario: Scenario, enc: Encounter, axis: int) -> list[tuple[int, ...]]:
    """Allowed side signs per keep-out, from the scenario's ``side`` option."""
    forced: list[str | None]
    n = len(scenario.intruders)
    if isinstance(scenario.side, str):
        forced = [None if scenario.side == "auto" else scenario.side] * n
    else:
        forced = list(scenario.side)
    out = []
    for ko in enc.keepouts:
        name = forced[ko.intruder]
        # a global side applies to the intruders the planned route is in conflict with
        if name is not None and (enc.conflicts[ko.intruder] or not isinstance(scenario.side, str)):
            out.append((SIDE_SIGN[name],))
        else:
            out.append((1, -1))
    return out


class Planner:
    """Transcription and QP built once; encounters solved many times.

    Parameters
    ----------
    scenario : Scenario
        Fixes the vehicle, limits, weights, maneuver, horizon, safety distance and the mesh
        (built around this encounter's keep-out windows).
    solver : {"CLARABEL", "OSQP"}
        QP solver. A side whose QP another solver fails, or declares infeasible, is re-solved
        with :data:`FALLBACK_SOLVER` (Clarabel), and the candidate's ``status_detail`` says so.
        An inaccurate infeasibility is never taken as one: it is confirmed by a phase-1 LP
        (:meth:`~cvxavoid.convex.problem.ChannelQP.confirm_infeasible`), and an unconfirmed
        one is a failure (the side is not pruned; the search is not certified).
    maneuver, side : str, optional
        Override the scenario's maneuver / side.
    fast : bool or {"active_set", "clarabel", "osqp"}
        Solve the QPs with :class:`cvxavoid.convex.fastpath.FastQP` (the one way to use the
        fast path). ``True`` (= ``"active_set"``): the exact warm-started active-set solver,
        the same optimum (KKT-checked; anything it cannot certify goes to the plain solve), a
        certified re-solve ~20x faster than the plain CVXPY + Clarabel path once built (see
        benchmarks/README.md); building it costs more (matrix extraction, and a JIT
        compilation on first use with numba). ``"clarabel"`` / ``"osqp"``: that solver's own
        API on the extracted matrices (``solver`` should name the same solver). Default
        False: the plain CVXPY path.
    qp_options : mapping, optional
        Extra options of ``solver`` for every plain QP solve (e.g. ``{"time_limit": 20.0}``
        for HiGHS), over :func:`cvxavoid.convex.problem.solver_options`.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        solver: str = "CLARABEL",
        maneuver: str | None = None,
        side: str | None = None,
        fast: bool | str = False,
        qp_options: Mapping | None = None,
    ) -> None:
        t0 = time.perf_counter()
        if fast is not False and (not isinstance(fast, bool | str) or fast not in FAST_METHODS):
            raise ProblemError(
                f"fast: {fast!r} is not one of False, True, 'active_set', 'clarabel', 'osqp'"
            )
        self.fast = fast
        self.qp_options = dict(qp_options or {})
        scenario = resolve_maneuver(scenario, maneuver, side)  # parse
        if scenario.maneuver not in ("lateral", "vertical"):
            raise ProblemError(
                "maneuver: a Planner plans one channel ('lateral' or 'vertical'); plan 'free' "
                "maneuvers (all channels at once, SCP) with cvxavoid.plan or cvxavoid.free.scp.solve_free"
            )
        self.scenario = scenario
        self.channel = scenario.maneuver
        self.axis = CHANNEL_AXIS[self.channel]
        self.model: ChannelModel = channel_model(scenario.vehicle, self.channel, scenario.input_limits)
        self.scaling: ChannelScaling = channel_scaling(self.model, scenario.weights, scenario.safety_distance)
        self._time_scales = time_scales(scenario, self.model)  # the resolve check's (fixed fields)
        enc = analyze(scenario, self.axis)  # geometry
        self.disc: Discretization = discretize(scenario, self.model, enc.keepouts)  # mesh, samples
        self.transcription = Transcription(self.model, self.disc.mesh, self.scaling)  # transcribe
        self.solver = solver.upper()
        self._build_qp()  # convex problem
        self.build_time = time.perf_counter() - t0

    def state_bounds(self) -> list[tuple]:
        """The QP's constant bounds ``(rows, lo, hi)`` (scaled) besides the input limits at the
        LG points (:func:`cvxavoid.convex.problem.constant_bounds`): the input polynomial between LG
        points and the attitude limit. Other planners on the same transcription (the NLP
        reference) impose the same rows."""
        return constant_bounds(self.transcription, self.disc.options, self.scenario.attitude_limit)

    def _build_qp(self) -> None:
        self.sample_rows = rows = self.disc.sample_rows(self.transcription)
        self.qp = ChannelQP(self.transcription, rows, self.solver, self.state_bounds(), self.qp_options,
                            node_inputs=self.disc.options["inputs"] != "bernstein")
        if self.fast is not False:
            from cvxavoid.convex.fastpath import FastQP  # builds on problem.py

            self.qp = FastQP(self.qp, FAST_METHODS[self.fast])
        self._fallback: ChannelQP | None = None  # built on the first failure (_retry)
        spacing = 0.5 * self.scaling.time_scale
        self.relaxation = PointRelaxation(self.transcription, rows, self.disc.sample_t, spacing,
                                          compiled=self.fast is not False)
        if self.fast is not False:
            warm_bounds()  # compile (or load) the compensation kernel now, not in a solve
            warm_sampling()  # and the output samples' kernel
            if self.qp.method == "active_set":
                _warm_active_set()  # and the active set's

    # ------------------------------------------------------------------ solve
    def solve(self, scenario: Scenario | None = None) -> PlanResult:
        """Plan ``scenario`` (default: the one the planner was built for).

        The new encounter must share the vehicle, limits, weights, maneuver, horizon and safety
        distance. It is solved on the planner's mesh and QP when they resolve it; otherwise on
        a copy, which the planner never keeps (a later solve does not depend on an earlier one):

        - keep-out windows outside the sampled region: a copy on the discretization a fresh
          ``Planner`` would build for this encounter;
        - a fresh discretization's fine region beyond this mesh's by more than ``FINE_SLACK``
          segments: likewise a copy on the fresh discretization;
        - a plan touching a window's bound where a fresh sampling of that window would lower
          the chord compensation, and costing more than ``RESOLVE_RTOL`` relative above the
          relaxation with those lower bounds: a copy on the samples a fresh discretization
          lays on this mesh, and the side search again;
        - a dip of the continuous-time separation below r: a copy with samples at the dip;
        - a segment whose a posteriori error (:mod:`cvxavoid.transcription.error`) exceeds the
          ``mesh_tolerance``: a copy on the hp-refined mesh, and the side search again (the
          certificate speaks of the refined problem), at most ``MAX_MESH_ROUNDS`` times.
        """
        t_start = time.perf_counter()
        scenario = self.scenario if scenario is None else scenario
        self._check_compatible(scenario)
        enc = analyze(scenario, self.axis)
        choices = _choices(scenario, enc, self.axis)
        base = {"build": self.build_time, "compile": self.qp.compile_time}
        if not any(enc.conflicts):
            return self._result(scenario, enc, choices, None, None, {}, t_start, base, 0.0, 0)
        t_check = time.perf_counter()
        work = self._resolving(scenario, enc)  # the planner itself, or a copy that resolves enc
        base["resolve"] = time.perf_counter() - t_check
        resampled = work is not self  # a copy's samples are laid for this encounter
        search_time = refinements = rounds = 0
        t_verify = time.perf_counter()
        tol = work.disc.options["mesh_tolerance"] * scenario.safety_distance
        previous = None  # the mesh and errors of the round before (refine_mesh's observed rates)
        while True:
            t_search = time.perf_counter()
            sampled = work._sampled(enc)  # the keep-outs at the samples: the search's and the check's
            search = work._search(enc, choices, sampled)  # solve
            search_time += time.perf_counter() - t_search
            work, best, trajs, ver, n_dip = work._verified(search, enc, scenario)
            refinements += n_dip
            if best is not None and not resampled:
                resampled = True
                t_check = time.perf_counter()
                coarse = work._too_coarse(enc, best, sampled)
                base["resolve"] += time.perf_counter() - t_check
                if coarse:  # on the samples a fresh discretization lays on this mesh
                    work = work._with(discretize(scenario, self.model, enc.keepouts, mesh=work.disc.mesh))
                    continue
            if (best is None or ver.mesh_error <= tol or rounds == MAX_MESH_ROUNDS
                    or work.disc.options["mesh"] != "auto"):
                break
            mesh = refine_mesh(work.disc.mesh, ver.segment_errors, tol, previous=previous)
            previous = (work.disc.mesh, ver.segment_errors)
            work = work._on(discretize(scenario, self.model, enc.keepouts, mesh=mesh))
            rounds += 1
        base["rebuilds"] = int(work.qp is not self.qp)
        base["verify"] = time.perf_counter() - t_verify - search_time
        base["mesh_rounds"] = rounds
        # the refinement stopped with the error above the tolerance: the plan is the optimum of
        # the last discretization, which does not meet the accuracy asked for
        unconverged = best is not None and work.disc.options["mesh"] == "auto" and ver.mesh_error > tol
        return work._result(
            scenario, enc, choices, search, best, trajs, t_start, base, search_time, refinements, ver,
            unconverged=unconverged,
        )

    def _verified(self, search: SideSearch, enc: Encounter, scenario: Scenario):
        """Verify the search's best plan; where the separation dips below r between samples,
        add samples there (on a copy) and re-solve the chosen sides. Returns the planner copy
        used, the best candidate, its trajectories, verification and the dip rounds."""
        best, work, trajs, ver, rounds = search.best, self, {}, None, 0
        if best is None:
            return work, best, trajs, ver, rounds
        trajs = {self.axis: self.transcription.unpack(best.solution.z)}  # postsolve
        while True:
            ver = work._verify(trajs, enc, scenario)  # check
            if ver.safe or work.disc.keepout_mode != "dense" or rounds == MAX_REFINEMENTS:
                break
            # add sample times at the dips and re-solve the chosen sides
            work = work._with(work.disc.with_samples(_dip_times(trajs, enc, scenario)))
            rounds += 1
            sol = work._solve_signs(enc, dict(enumerate(best.signs)))
            if sol.status != OPTIMAL:
                break
            best = type(best)(best.signs, OPTIMAL, sol.objective, sol, True)
            trajs = {self.axis: work.transcription.unpack(sol.z)}
        return work, best, trajs, ver, rounds

    def _verify(self, trajs, enc: Encounter, scenario: Scenario):
        """:func:`verify_plan` with this planner's limits and mesh tolerance."""
        opts = self.disc.options
        return verify_plan(
            trajs,
            {self.axis: self.model},
            enc.tracks,
            scenario.safety_distance,
            scenario.horizon,
            attitude_limit=scenario.attitude_limit,
            limit_rtol=LIMIT_RTOL if opts["inputs"] == "bernstein" else None,
            mesh_tolerance=opts["mesh_tolerance"] * scenario.safety_distance,
        )

    def _resolving(self, scenario: Scenario, enc: Encounter) -> Planner:
        """This planner if its mesh resolves ``enc`` (:meth:`_resolves`); else a copy on the
        fresh discretization, the only case that builds one."""
        if self._resolves(scenario, enc):
            return self
        return self._on(discretize(scenario, self.model, enc.keepouts))

    def _resolves(self, scenario: Scenario, enc: Encounter) -> bool:
        """Whether this planner's mesh resolves ``enc`` as a fresh discretization would: every
        window in the sampled region, the same options, every fine segment of the fresh mesh
        also a fine segment of this one (the fine segments lie on one global grid), up to
        ``FINE_SLACK`` segments at the ends.

        Decided in closed form from the windows (:func:`~cvxavoid.transcription.
        discretization.resolution`: the fresh options and fine region, no mesh or samples).
        The options include the fine segment, which a short window shortens
        (:func:`~cvxavoid.transcription.discretization.fine_segment`): a mesh of longer
        segments does not resolve it."""
        options, fine = resolution(scenario, self.model, enc.keepouts, self._time_scales)
        if options != self.disc.options or not all(self.disc.covers(ko) for ko in enc.keepouts):
            return False
        # the fine regions may differ by a segment or two at their ends, where the plan has
        # decayed to ~1e-5 of its peak and the mesh is the first graded segments; the error
        # estimate checks the result
        slack = FINE_SLACK * options["segment_duration"] if fine else 0.0
        return all(any(a - slack <= fa and fb <= b + slack for a, b in self.disc.fine) for fa, fb in fine)

    def _too_coarse(self, enc: Encounter, best, sampled: SampledKeepOuts | None = None) -> bool:
        """Whether this planner's sampling of the windows makes the bounds that the plan
        ``best`` touches conservative enough to cost it more than ``RESOLVE_RTOL`` relative.

        A fresh discretization samples each window at its own angle samples and ends
        (:func:`~cvxavoid.transcription.discretization.keepout_samples`); the planner's
        samples were laid for its own windows, so its chord compensation of a new window can
        be larger where the plan touches the bound. Where it is not (the compensation of every
        row the plan binds is the same with those times added), the plan is also the optimum
        of the relaxation below, and nothing is solved. With the keep-out rows' multipliers
        (the plain path), the Lagrangian is linear in the bounds, so the relaxation costs at
        least the plan's cost minus the multipliers times the bound changes (weak duality):
        when that cannot reach ``RESOLVE_RTOL``, nothing is solved either; it is first bounded
        for every finer sampling at once from the compensation itself (:func:`_exact_gain`),
        which needs no finer sampling. Otherwise the side
        is solved again with the bounds that sampling those times as well gives the planner's rows
        (:class:`~cvxavoid.convex.bounds.SampledKeepOuts` ``finer``): a relaxation of the
        finer sampling, so its cost is a lower bound on what re-sampling could reach. The
        sampling is too coarse when the plan costs more than that by over ``RESOLVE_RTOL``;
        the caller then solves on the samples a fresh discretization lays on this mesh (not
        the union: the planner's own samples in a window add rows whose compensation, on a
        graze, costs more than 1e-3). ``sampled``: the search's keep-outs (:meth:`_sampled`),
        used when they were sampled at this planner's times."""
        if self.disc.keepout_mode != "dense":
            return False
        r = self.scenario.safety_distance
        if sampled is None or sampled.t is not self.disc.sample_t:
            sampled = self._sampled(enc)
        duals = best.solution.bound_duals
        per_metre = float(self.scaling.length(1.0))
        limit = RESOLVE_RTOL * best.objective
        if duals is not None and _exact_gain(best.signs, sampled, duals, per_metre) <= limit:
            return False  # no finer sampling can gain RESOLVE_RTOL: the test below would say so
        finer = sampled.refined(keepout_samples(enc.keepouts))
        d = self.sample_rows @ best.solution.z  # scaled deviation at the samples
        tol = self.scaling.length(1e-6 * r)
        assignment = {k: s for k, s in enumerate(best.signs) if s}
        lo, hi = self._bounds(enc, assignment, sampled)
        lo_f, hi_f = self._bounds(enc, assignment, finer)
        binding = (d - lo <= tol) | (hi - d <= tol)
        gain = np.maximum(lo - lo_f, hi_f - hi)
        if np.max(gain[binding], initial=0.0) <= self.scaling.length(CLEAR_RTOL * r):
            return False  # the plan is the relaxation's optimum too
        if duals is not None:  # weak duality: the relaxation gains at most mu . (bound change)
            changed = (lo != lo_f) | (hi != hi_f)
            bound = float(duals[0][changed] @ (lo - lo_f)[changed] + duals[1][changed] @ (hi_f - hi)[changed])
            if bound <= limit:
                return False
        relaxed = self._solve_signs(enc, assignment, (lo_f, hi_f))
        gain = best.objective - relaxed.objective
        return not (relaxed.status == OPTIMAL and gain <= limit)

    def _with(self, disc: Discretization) -> Planner:
        """A copy of this planner on ``disc`` (its own QP); ``self`` is unchanged, so a later
        encounter never inherits an earlier one's extra samples or refined mesh."""
        work = copy.copy(self)
        # a per-instance wrapper of _build_qp (enable_fast_path) would rebuild the original's
        # QP; the copy builds its own with the class's method
        vars(work).pop("_build_qp", None)
        work.disc = disc
        work._build_qp()
        return work

    def _on(self, disc: Discretization) -> Planner:
        """A copy of this planner on ``disc`` with a new mesh: its own transcription and QP."""
        work = copy.copy(self)
        work.transcription = Transcription(self.model, disc.mesh, self.scaling)
        return work._with(disc)

    def _check_compatible(self, scenario: Scenario) -> None:
        """Refuse a scenario that differs from the planner's in a field other than
        :data:`ENCOUNTER_FIELDS` and the discretization (which the resolve check handles)."""
        ref = self.scenario
        if scenario is ref or _fixed(scenario) == _fixed(ref):
            return  # the usual case, in one comparison; else the first field that differs
        for name in FIXED_FIELDS[:-1]:
            if getattr(scenario, name) != getattr(ref, name):
                raise ProblemError(
                    f"{name}: differs from the scenario this Planner was built for; build a new Planner"
                )
        if scenario.maneuver != ref.maneuver:
            raise ProblemError("maneuver: differs from the Planner's; build a new Planner")

    def _sampled(self, enc: Encounter) -> SampledKeepOuts:
        """The keep-outs of ``enc`` at this planner's sample times (each sampled on first use)."""
        return SampledKeepOuts(enc.keepouts, self.disc.sample_t, self.disc.keepout_mode == "dense",
                               compiled=self.fast is not False)

    def _bounds(
        self, enc: Encounter, assignment: dict[int, int], sampled: SampledKeepOuts | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scaled keep-out bounds at the sample times for a side assignment. With ``sampled``
        (the search's), computed once per assignment and shared, read-only: a node's lower
        bound, its QP and the resolve check use the same arrays."""
        shared = sampled is not None
        sampled = sampled if shared else self._sampled(enc)
        key = tuple(sorted([ks for ks in assignment.items() if ks[1]]))
        if key not in sampled.memo:  # scaled: in units of the scaling's length (m per unit)
            lo, hi = sampled.bounds(dict(key), UNBOUNDED * self.scenario.safety_distance,
                                    self.scaling.state_scale.item(0), read_only=shared)
            if not shared:
                return lo, hi
            sampled.memo[key] = lo, hi
        return sampled.memo[key]

    def _solve_signs(
        self, enc: Encounter, assignment: dict[int, int],
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> QPSolution:
        blocked = _boundary_conflict(enc, assignment, self.scenario.horizon)
        if blocked:
            return QPSolution(INFEASIBLE, float("nan"), None, None, 0.0, 0.0, blocked)
        bounds = bounds or self._bounds(enc, assignment)
        sol = self.qp.solve(*bounds)
        if sol.status != OPTIMAL:
            sol = self._retry(bounds, sol)
        if sol.status == INFEASIBLE_INACCURATE:
            sol = self.qp.confirm_infeasible(*bounds, sol)  # the fallback has the same rows
        return sol

    def _retry(self, bounds: tuple[np.ndarray, np.ndarray], failed: QPSolution) -> QPSolution:
        """Re-solve a side whose QP failed, or was declared infeasible, with
        :data:`FALLBACK_SOLVER` (unless that is the solver that said so); the result says so in
        ``solver_status``. An infeasible side prunes the search, so that status is not taken
        from a first-order method on trust: OSQP declared a feasible side of Simulation I
        infeasible on a single N = 11 interval. A side that still fails stays a failure, and
        the search is then not certified (status ``solver_error``). An inaccurate infeasibility
        that comes back is confirmed or refuted by the caller (:meth:`_solve_signs`)."""
        if self.solver == FALLBACK_SOLVER:
            return failed
        if self._fallback is None:
            self._fallback = ChannelQP(self.transcription, self.sample_rows, FALLBACK_SOLVER,
                                       self.state_bounds())
        sol = self._fallback.solve(*bounds)
        detail = (f"{self.solver}: {failed.solver_status}; "
                  f"re-solved with {FALLBACK_SOLVER}: {sol.solver_status}")
        time_ = (failed.solver_time or 0.0) + (sol.solver_time or 0.0)
        return QPSolution(sol.status, sol.objective, sol.z, sol.eq_duals,
                          failed.solve_time + sol.solve_time, time_, detail, sol.bound_duals)

    def _search(self, enc: Encounter, choices, sampled: SampledKeepOuts | None = None) -> SideSearch:
        t = self.disc.sample_t
        rows = self.sample_rows
        sampled = self._sampled(enc) if sampled is None else sampled

        def bounds(a: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
            return self._bounds(enc, a, sampled)  # once per node: its lower bound and its QP

        def clear_of(z: np.ndarray, k: int) -> int:
            ko = enc.keepouts[k]
            inside = (t >= ko.t_in) & (t <= ko.t_out)
            if not inside.any():
                return 0
            d = (rows[np.flatnonzero(inside)] @ z) * self.scaling.state_scale[0]
            c, rho = ko.center(t[inside]), ko.half_width(t[inside])
            tol = CLEAR_RTOL * ko.radius
            if np.all(d - c >= rho - tol):
                return 1
            if np.all(c - d >= rho - tol):
                return -1
            return 0

        bound = self.relaxation.bound
        return search_sides(
            len(enc.keepouts),
            choices,
            lambda a: self._solve_signs(enc, a, bounds(a)),
            clear_of,
            lambda a: bound(*bounds(a)),
        )

    # ------------------------------------------------------------------ result
    def _result(
        self, scenario, enc, choices, search, best, trajs, t_start, timings, search_time, refinements,
        ver=None, *, unconverged: bool = False,
    ):
        axis = self.axis
        n_intr = len(scenario.intruders)
        passing: list[str | None] = [None] * n_intr
        if best is None:
            status = OPTIMAL if search is None else (SOLVER_ERROR if search.errors else INFEASIBLE)
            trajs = {axis: ChannelTrajectory.zero(scenario.horizon, self.model.n_states)}
            cost = 0.0 if search is None else float("nan")
        else:
            # a side whose QP failed may have been cheaper: the plan is safe but not certified
            status = SOLVER_ERROR if search.errors else OPTIMAL
            cost = self.scaling.unscale_cost(best.objective)
            for k, sign in enumerate(best.signs):
                if sign:
                    passing[enc.keepouts[k].intruder] = SIDE_NAMES[axis][0 if sign > 0 else 1]
        side = [s if c else None for s, c in zip(passing, enc.conflicts, strict=False)]
        if ver is None:
            t_verify = time.perf_counter()
            ver = self._verify(trajs, enc, scenario)
            timings = dict(timings, verify=time.perf_counter() - t_verify)
        timings = dict(timings, search=search_time)
        candidates, certificate = _certificate(search, enc, axis, scenario, choices, self.scaling.cost_scale)
        if unconverged and status == OPTIMAL:
            status = NOT_CONVERGED
            tol = self.disc.options["mesh_tolerance"] * scenario.safety_distance
            rounds = int(timings.get("mesh_rounds", 0))
            unmet = (
                f"mesh refinement stopped after {rounds} round{'' if rounds == 1 else 's'} "
                f"(MAX_MESH_ROUNDS) with the mesh error {ver.mesh_error:.3g} m "
                f"({ver.mesh_error / scenario.safety_distance:.3g} r) above the tolerance {tol:.3g} m "
                f"(discretization.mesh_tolerance {self.disc.options['mesh_tolerance']:g} r)"
            )
            certificate = dict(certificate, certified=False,
                               summary=f"not certified: {unmet}; on the last mesh, {certificate['summary']}")
        if search is not None:
            solver = 0.0
            for c in search.candidates:
                if c.solution is not None:
                    solver += c.solution.solver_time or 0.0
            timings["solver"] = float(solver)
            timings["qp_solves"] = certificate["qp_solves"]
        timings["refinements"] = refinements
        # the output samples, by the operators the mesh's layout keeps at these times
        sampling = self.transcription.layout.uniform(scenario.horizon, OUTPUT_SAMPLES)
        frame = enc.frame
        position, control = sampling.world(trajs[axis], frame.p0, frame.v, frame.axes[axis])
        message = ""
        if status == INFEASIBLE:
            reasons = {c["status_detail"] for c in candidates if "safety distance" in c["status_detail"]}
            message = (
                "; ".join(sorted(reasons))
                or "no side combination is feasible with these input limits and horizon"
            )
        elif status == SOLVER_ERROR:
            message = "the QP solver failed on: " + ", ".join(
                c["status_detail"] for c in candidates if c["status"] == SOLVER_ERROR
            )
            if best is not None:
                message += (
                    "; the trajectory returned is the best of the sides that solved "
                    f"({'verified' if ver.ok else 'verification failed'}), not certified optimal"
                )
        elif status == NOT_CONVERGED:
            checked = "verified" if ver.ok else "verification failed: " + "; ".join(ver.problems)
            message = f"{unmet}; the plan returned is the optimum on the last mesh, not a converged one " \
                      f"({checked})"
        elif not ver.ok:
            message = "verification failed: " + "; ".join(ver.problems)
        timings["total"] = time.perf_counter() - t_start
        return PlanResult(
            status=status,
            cost=cost,
            side=side,
            conflict=any(enc.conflicts),
            min_separation=ver.min_separation,
            min_separation_time=ver.min_separation_time,
            solve_time=search_time,
            solver=self.solver,
            t=sampling.t.copy(),
            position=position,
            control=control[:, None],
            maneuver=self.channel,
            control_names=[self.model.input_name],
            conflicts=enc.conflicts,
            passing_sides=passing,
            planned_min_separation=enc.planned_separation,
            verification=ver,
            certificate=certificate,
            candidates=candidates,
            mesh=_mesh_summary(self, segment_errors=ver.segment_errors, mesh_error=ver.mesh_error,
                               rounds=int(timings.get("mesh_rounds", 0))),
            timings=timings,
            message=message,
            scenario=scenario,
            frame=enc.frame,
            trajectories=trajs,
            state_names=list(self.model.state_names),
        )


def _boundary_conflict(enc: Encounter, assignment: dict[int, int], horizon: float) -> str:
    """An exact infeasibility certificate, or "": the route must be left and rejoined in
    equilibrium (d = 0 at t = 0 and t = T), so a side whose bound excludes d = 0 at either end
    cannot be satisfied by any trajectory."""
    for k, sign in assignment.items():
        if not sign:
            continue
        ko = enc.keepouts[k]
        for t in (0.0, horizon):
            if ko.t_in <= t <= ko.t_out and sign * float(ko.bound(np.array([t]), sign)[0]) > 0:
                return (
                    f"intruders[{ko.intruder}] keeps the planned position at t = {t:g} s inside the "
                    "safety distance, where the own UAV must be back on its route"
                )
    return ""


def _exact_gain(
    signs, sampled: SampledKeepOuts, duals: tuple[np.ndarray, np.ndarray], per_metre: float
) -> float:
    """An upper bound on the weak-duality gain bound of :meth:`Planner._too_coarse` for every
    finer sampling at once, without sampling one: ``sum_k sum_j mu_j u_kj`` over the keep-outs
    ``k`` and the rows ``j`` they bound on their side, with ``mu`` that side's multipliers and
    ``u_kj`` the compensated minus the exact half-width (:meth:`~cvxavoid.convex.bounds.
    SampledKeepOuts.excess`; ``inf`` if a row beside a window has a multiplier), in scaled
    units (``per_metre``). A finer sampling's relaxed bound on a row of a window is at least
    the exact one (``c + s rho``) of the keep-out that sets the row's bound, so it moves the
    bound by at most that keep-out's ``u_kj``: when this sum is below ``RESOLVE_RTOL`` of the
    cost, so is the bound that the finer sampling's bounds give."""
    total = 0.0
    for k, s in enumerate(signs):
        if s:
            total += sampled.excess(k, duals[0] if s > 0 else duals[1])
    return total * per_metre


def _dip_times(trajs, enc: Encounter, scenario: Scenario) -> np.ndarray:
    """Times of the continuous-time separation minima that fall below r."""
    lows = dip_times(trajs, enc.tracks, scenario.safety_distance, scenario.horizon, DIP_RTOL)
    return np.concatenate(lows) if lows else np.array([])


def _certificate(
    search: SideSearch | None,
    enc: Encounter,
    axis: int,
    scenario: Scenario,
    choices: list[tuple[int, ...]],
    scale: float,
):
    """Candidates (costs in SI with the cost ``scale``) and the certificate of a side search."""
    if search is None:
        return [], {
            "method": "none",
            "certified": True,
            "qp_solves": 0,
            "summary": "planned route is conflict-free: cost 0 is the global minimum",
        }
    names = SIDE_NAMES[axis]
    intruder = [ko.intruder for ko in enc.keepouts]
    n_intr = len(scenario.intruders)
    # one pass over the nodes: their records and the tallies of the certificate's account
    cands = []
    solved = fallbacks = full = partial = by_bound = infeasible = 0
    for c in search.candidates:
        sides: list[str | None] = [None] * n_intr
        below = 1  # the combinations under the node: its keep-outs without a side yet
        for k, sign in enumerate(c.signs):
            if sign:
                sides[intruder[k]] = names[0 if sign > 0 else 1]
            else:
                below *= len(choices[k])
        if c.solution is not None:
            detail = c.solution.solver_status
            solved += 1
            fallbacks += "re-solved with" in detail
            partial += not c.complete and 0 in c.signs
        else:
            detail = c.status
        full += c.complete
        if c.status == "pruned":
            by_bound += below
        elif c.status == INFEASIBLE:
            infeasible += below
        cands.append({
            "sides": sides,
            "status": c.status,
            "status_detail": detail,
            "cost": c.objective * scale if math.isfinite(c.objective) else None,
            "complete": c.complete,
            "lower_bound": c.lower_bound * scale,
        })
    k = len(enc.keepouts)
    n_comb = math.prod(map(len, choices))
    forced = n_comb < 2**k
    scope = (
        "every side combination allowed by the 'side' option"
        if forced
        else "both sides of every keep-out window"
    )
    cert = {
        "method": "branch_and_bound",
        "keepouts": k,
        "combinations": n_comb,
        "qp_solves": solved,
        "pruned_by_bound": search.pruned_bound,
        "pruned_infeasible": search.pruned_infeasible,
        "solver_failures": search.errors,
        "fallback_solves": fallbacks,
        "certified": search.certified and search.best is not None,
        "scope": scope,
    }
    if cert["certified"]:
        cert["summary"] = f"global optimum over {scope}: " + _search_account(
            n_comb, full, by_bound, infeasible, solved, partial
        )
    elif search.errors:
        cert["summary"] = f"not certified: {search.errors} QP solve(s) failed"
    else:
        cert["summary"] = (f"infeasible: none of the {n_comb} side combination"
                           f"{'' if n_comb == 1 else 's'} has a feasible plan")
    return cands, cert


def _search_account(n_comb: int, full: int, by_bound: int, infeasible: int, qps: int, partial: int) -> str:
    """What happened to each side combination, in words that add up to ``n_comb``: ``full``
    solved as a QP, ``by_bound`` ruled out by a lower bound, ``infeasible``, the rest dominated
    by a relaxation; ``qps`` QPs solved, ``partial`` of them with keep-outs left out."""
    # completions of a relaxation whose solution already clears their keep-outs: none is cheaper
    dominated = n_comb - full - by_bound - infeasible
    parts = [f"{full} solved as a QP" + (" (the cheapest is the optimum)" if full > 1 else "")]
    if by_bound:
        parts.append(f"{by_bound} ruled out by a lower bound")
    if infeasible:
        parts.append(f"{infeasible} infeasible")
    if dominated:
        parts.append(f"{dominated} no cheaper than a relaxation whose plan already clears them")
    text = f"of {_plural(n_comb, 'side combination')}, " + ", ".join(parts)
    text += f"; {_plural(qps, 'QP')} solved in all"
    if partial:
        text += f", {partial} of them with some keep-outs left out (a lower bound)"
    return text


def _plural(n: int, word: str) -> str:
    """``n`` and ``word``, plural unless ``n`` is 1."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def _mesh_summary(planner: Planner, **extra) -> dict:
    """``planner.disc.describe() | extra``, the description computed once per discretization
    (kept on the planner with the discretization it describes; a copy on another one computes
    its own). The lists in it are copies, so results do not share them."""
    kept = planner.__dict__.get("_described")
    if kept is None or kept[0] is not planner.disc:
        kept = (planner.disc, planner.disc.describe())
        planner._described = kept
    summary = kept[1]
    return dict(summary, breaks=list(summary["breaks"]), degrees=list(summary["degrees"]), **extra)
