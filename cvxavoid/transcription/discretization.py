"""Discretization options: the mesh and the keep-out sample times, with their defaults.

``scenario.discretization`` keys (all optional):

==================== ============================================= ==========================
key                  meaning                                       default
==================== ============================================= ==========================
mesh                 ``auto`` (conflict-resolved multi-interval)     ``auto``
                     or ``single`` (one global polynomial)
degree               LG points per segment                         6 (auto), 41 (single)
segment_duration     fine-segment length in s (auto mesh)          min(6 / omega, 3 s)
                                                                   (0.84 s lateral, 3 s vert.)
keepout              ``dense`` (sample times + compensation) or    ``dense``
                     ``nodes`` (collocation points only, as in
                     the paper; the path may cut the sphere)
samples_per_segment  uniform keep-out samples per segment          2 * degree + 2
inputs               input limits at the LG points (``nodes``) or  ``dense``
                     also at samples_per_segment + 1 uniform
                     points of every segment (``dense``)
==================== ============================================= ==========================

Defaults were chosen by the convergence study in ``tests/test_accuracy.py``: on every bundled
encounter the default mesh is within 0.5 % (in fact ~1e-4) of the fine-grid reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from cvxavoid.encounter.geometry import KeepOut
from cvxavoid.exceptions import ProblemError
from cvxavoid.scenario import Scenario
from cvxavoid.transcription.collocation import Transcription
from cvxavoid.transcription.mesh import Mesh, conflict_mesh, merge_intervals, single_interval
from cvxavoid.transcription.model import ChannelModel, characteristic_frequency, slowest_decay_rate

__all__ = ["Discretization", "discretize", "DEFAULT_DEGREE", "SINGLE_DEGREE"]

DEFAULT_DEGREE = 6
#: where input limits are imposed: "nodes" (the LG points, standard for pseudospectral methods,
#: but the input polynomial then overshoots between them by up to 1.6 N over a 1.2 N limit) or
#: "dense" (also at uniform points of every segment: eq. (6) holds in continuous time to ~1 %)
DEFAULT_INPUTS = "dense"
SINGLE_DEGREE = 41
#: fine segment length in characteristic times 1/omega, and at most MAX_SEGMENT seconds (so a
#: window of a few seconds spans several segments: the vertical channel's 1/omega is 0.62 s)
SEGMENT_TIMES = 6.0
MAX_SEGMENT = 3.0
#: the unconstrained optimum decays by this factor over the mesh margin
MARGIN_DECAY = 1e-5
#: keep-out samples per window equally spaced in angle (clustered at the window edges)
ANGLE_SAMPLES = 200
#: padding of the sampled region around each window, in characteristic times
PAD_TIMES = 8.0


@dataclass(frozen=True)
class Discretization:
    """Mesh, keep-out sample times and the region they cover."""

    mesh: Mesh
    keepout_mode: str
    sample_t: np.ndarray
    sample_seg: np.ndarray
    covered: tuple[tuple[float, float], ...]
    options: dict

    def sample_rows(self, tr: Transcription) -> sp.csr_matrix:
        """Rows mapping the scaled variables to the deviation at the sample times."""
        if self.keepout_mode == "nodes":
            return tr.node_rows()[1]
        return tr.state_rows(self.sample_t, segments=self.sample_seg)

    def with_samples(self, times: np.ndarray) -> Discretization:
        """A copy with extra sample times (dense mode)."""
        t, seg = self.mesh.sample_points(np.concatenate([self.sample_t, np.asarray(times, dtype=float)]))
        return replace(self, sample_t=t, sample_seg=seg)

    def check_covers(self, keepouts: Sequence[KeepOut]) -> None:
        """Raise ProblemError unless every window lies in the sampled (fine) region."""
        for ko in keepouts:
            if not any(a - 1e-9 <= ko.t_in and ko.t_out <= b + 1e-9 for a, b in self.covered):
                raise ProblemError(
                    f"intruders[{ko.intruder}]: keep-out window [{ko.t_in:.3f}, {ko.t_out:.3f}] s is "
                    "outside the region this mesh resolves; build a new Planner for this encounter"
                )

    def describe(self) -> dict:
        """JSON-friendly summary."""
        return self.mesh.describe() | {
            "keepout": self.keepout_mode,
            "samples": int(len(self.sample_t)),
            "options": self.options,
        }


def _ramp_time(scenario: Scenario, model: ChannelModel, keepouts: Sequence[KeepOut]) -> float:
    """Extra mesh margin when an attitude limit caps the acceleration at ``g tan(limit)``.

    The maneuver then starts earlier: reaching the largest deviation D that either side of a
    window asks for, accelerating and decelerating at the cap, takes ``2 sqrt(D / a_max)``.
    """
    lim = scenario.attitude_limit
    if lim is None or model.attitude_state is None or not keepouts:
        return 0.0
    a_max = scenario.vehicle.gravity * math.tan(lim)
    need = 0.0
    for k in keepouts:
        t = np.linspace(k.t_in, k.t_out, 64)
        need = max(need, float(np.max(np.abs(k.center(t)) + k.half_width(t))))
    return 2.0 * math.sqrt(need / a_max)


def discretize(scenario: Scenario, model: ChannelModel, keepouts: Sequence[KeepOut]) -> Discretization:
    """Resolve the discretization options of ``scenario`` for ``model`` and its keep-outs."""
    opts = dict(scenario.discretization)
    T = scenario.horizon
    tc = 1.0 / characteristic_frequency(model, scenario.weights)
    mode = opts.get("mesh", "auto")
    degree = int(opts.get("degree", SINGLE_DEGREE if mode == "single" else DEFAULT_DEGREE))
    keep = opts.get("keepout", "dense")
    per_seg = int(opts.get("samples_per_segment", 2 * degree + 2))
    windows = [(k.t_in, k.t_out) for k in keepouts]
    if mode == "single":
        mesh = single_interval(T, degree)
        seg = None
    else:
        seg = float(opts.get("segment_duration", min(SEGMENT_TIMES * tc, MAX_SEGMENT)))
        if seg > T:
            raise ProblemError(f"discretization.segment_duration: {seg:g} s is longer than the horizon")
        margin = math.log(1.0 / MARGIN_DECAY) / slowest_decay_rate(model, scenario.weights) + _ramp_time(
            scenario, model, keepouts
        )
        mesh = conflict_mesh(T, windows, segment_duration=seg, margin=margin, degree=degree)
    pad = PAD_TIMES * tc
    covered = tuple(merge_intervals([(max(0.0, a - pad), min(T, b + pad)) for a, b in windows]))
    resolved = {
        "mesh": mode,
        "degree": degree,
        "keepout": keep,
        "samples_per_segment": per_seg,
        "segment_duration": seg,
        "inputs": opts.get("inputs", DEFAULT_INPUTS),
    }
    if keep == "nodes":
        tau_nodes = np.concatenate(
            [
                a + (np.polynomial.legendre.leggauss(n)[0] + 1) * (b - a) / 2
                for a, b, n in zip(mesh.breaks[:-1], mesh.breaks[1:], mesh.degrees, strict=False)
            ]
        )
        return Discretization(mesh, keep, tau_nodes, mesh.segment_of(tau_nodes), covered, resolved)
    parts = []
    for a, b in covered:
        for s in range(mesh.n_segments):
            lo, hi = mesh.breaks[s], mesh.breaks[s + 1]
            if hi >= a and lo <= b:
                parts.append(np.linspace(lo, hi, per_seg + 1))
        parts.append(np.linspace(a, b, max(2, math.ceil((b - a) / (0.5 * tc)) + 1)))
    for k in keepouts:
        parts += [k.angle_samples(ANGLE_SAMPLES), np.array([k.t_in, k.t_out])]
    t = np.unique(np.concatenate(parts)) if parts else np.array([])
    inside = np.zeros(len(t), dtype=bool)
    for a, b in covered:
        inside |= (t >= a) & (t <= b)
    t = t[inside]
    if len(t):
        t = t[np.concatenate(([True], np.diff(t) > 1e-9 * T))]
    t, seg = mesh.sample_points(t)
    return Discretization(mesh, keep, t, seg, covered, resolved)
