"""Monte Carlo flights of a plan under random disturbances, and the quantile safety margin.

:func:`monte_carlo` flies ``runs`` seeded flights of one plan (vectorized in batches) and
summarizes the distribution of the continuous-time minimum separation and of the tracking
error (per run, the largest distance from the planned optimal position over the horizon).
A run *loses separation* when its minimum separation is below ``r (1 - SEPARATION_RTOL)``
(the tolerance every separation check of the project uses).

:func:`plan_with_margin` plans with the safety distance inflated by a margin ``m`` taken from
a quantile ``q`` of the tracking error. If a flight stays within ``m`` of its plan, the
triangle inequality gives separation ``>= (r + m) - m = r``, so at least a fraction ``q`` of
the flights keeps r. The quantile is estimated from pilot runs, by default with a
distribution-free upper confidence bound (an order statistic chosen with the binomial
distribution), re-estimated on the inflated plan (whose maneuver, hence tracking error, is
larger) until the margin covers it, and then checked on independent validation runs.

Long studies print a progress bar on stderr when it is a terminal (or when asked).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

from cvxavoid.flight.disturbances import Disturbances
from cvxavoid.flight.simulation import DEFAULT_DT, SimulationResult, Simulator, TrackingWeights
from cvxavoid.result import PlanResult
from cvxavoid.scenario import Scenario
from cvxavoid.verification.verify import SEPARATION_RTOL

__all__ = [
    "ProgressBar",
    "MonteCarloStats",
    "MarginDesign",
    "monte_carlo",
    "quantile_upper_bound",
    "plan_with_margin",
    "Study",
    "run_study",
    "TRACKING_QUANTILES",
    "VALIDATION_SEED_OFFSET",
]

#: Quantiles of the tracking error reported.
TRACKING_QUANTILES = (0.5, 0.9, 0.95, 0.99)
#: Validation runs of :func:`plan_with_margin` use ``seed + VALIDATION_SEED_OFFSET``.
VALIDATION_SEED_OFFSET = 1_000_003
#: Flights integrated together.
BATCH = 50


class ProgressBar:
    """A one-line text progress bar (no dependency).

    Parameters
    ----------
    total : float
        Amount of work (e.g. runs).
    label : str
    enabled : bool or None
        None: only when ``stream`` is a terminal.
    stream : text stream
        Default ``sys.stderr``.
    width : int
        Characters of the bar.
    """

    def __init__(self, total: float, label: str = "", *, enabled: bool | None = None,
                 stream: TextIO | None = None, width: int = 30) -> None:
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled
        self.total = float(total)
        self.label = label
        self.width = width
        self.done = 0.0
        self._t0 = time.perf_counter()
        self._last = -1

    def update(self, done: float) -> None:
        """Set the amount done and redraw when the bar changes."""
        self.done = min(max(float(done), 0.0), self.total)
        if not self.enabled:
            return
        frac = self.done / self.total if self.total else 1.0
        cells = int(round(frac * self.width))
        pct = int(frac * 100)
        if pct == self._last:
            return
        self._last = pct
        elapsed = time.perf_counter() - self._t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        eta_s = f", {eta:.0f} s left" if math.isfinite(eta) and frac < 1 else ""
        bar = "#" * cells + "-" * (self.width - cells)
        self.stream.write(f"\r{self.label} [{bar}] {pct:3d}% {int(self.done)}/{int(self.total)}"
                          f" ({elapsed:.1f} s{eta_s})")
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            self.update(self.total)
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class MonteCarloStats:
    """Statistics of ``runs`` flights of one plan.

    Attributes
    ----------
    runs, seed : int
    plant : str
    safety_distance : float
        The r the loss of separation is judged against (m).
    min_separation_p5, min_separation_median, min_separation_min : float
        Of the per-run continuous-time minimum separation (m).
    loss_of_separation_fraction : float
        Fraction of runs with minimum separation below ``r (1 - SEPARATION_RTOL)``.
    tracking_error : dict
        Quantiles (keys ``p50``, ``p90``, ``p95``, ``p99``) and ``max`` of the per-run
        largest distance from the planned optimal position (m).
    max_attitude_p95 : float
        95 % quantile of the per-run largest |roll| / |pitch| (rad).
    saturated_fraction_mean : float
        Mean fraction of the time some input is clipped by the input limits.
    min_separation, max_deviation : ndarray
        The per-run values.
    elapsed : float
        Wall time (s).
    """

    runs: int
    seed: int
    plant: str
    safety_distance: float
    min_separation_p5: float
    min_separation_median: float
    min_separation_min: float
    loss_of_separation_fraction: float
    tracking_error: dict
    max_attitude_p95: float
    saturated_fraction_mean: float
    min_separation: np.ndarray = field(repr=False)
    max_deviation: np.ndarray = field(repr=False)
    elapsed: float = 0.0

    @classmethod
    def from_runs(cls, min_sep: np.ndarray, max_dev: np.ndarray, max_att: np.ndarray,
                  sat: np.ndarray, *, r: float, seed: int, plant: str,
                  elapsed: float = 0.0) -> MonteCarloStats:
        """Summarize per-run arrays (length = runs)."""
        min_sep, max_dev = np.asarray(min_sep, float), np.asarray(max_dev, float)
        te = {f"p{round(q * 100)}": float(np.quantile(max_dev, q)) for q in TRACKING_QUANTILES}
        te["max"] = float(np.max(max_dev))
        lost = min_sep < r * (1.0 - SEPARATION_RTOL)
        return cls(
            runs=int(len(min_sep)), seed=int(seed), plant=plant, safety_distance=float(r),
            min_separation_p5=float(np.quantile(min_sep, 0.05)),
            min_separation_median=float(np.median(min_sep)),
            min_separation_min=float(np.min(min_sep)),
            loss_of_separation_fraction=float(np.mean(lost)), tracking_error=te,
            max_attitude_p95=float(np.quantile(max_att, 0.95)),
            saturated_fraction_mean=float(np.mean(sat)), min_separation=min_sep,
            max_deviation=max_dev, elapsed=float(elapsed))

    def to_dict(self, per_run: bool = False) -> dict:
        """JSON-friendly dict (the per-run arrays only if asked)."""
        out = {k: getattr(self, k) for k in (
            "runs", "seed", "plant", "safety_distance", "min_separation_p5",
            "min_separation_median", "min_separation_min", "loss_of_separation_fraction",
            "max_attitude_p95", "saturated_fraction_mean", "elapsed")}
        out["tracking_error"] = dict(self.tracking_error)
        if per_run:
            out["min_separation"] = self.min_separation.tolist()
            out["max_deviation"] = self.max_deviation.tolist()
        return _finite(out)


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def monte_carlo(result: PlanResult, *, runs: int = 100, seed: int = 0,
                disturbances: Disturbances | None = None, plant: str = "linear",
                simulator: Simulator | None = None, dt: float = DEFAULT_DT,
                gain: str = "finite", weights: TrackingWeights | None = None,
                plant_options: dict | None = None, safety_distance: float | None = None,
                batch: int = BATCH, progress: bool | None = None,
                label: str = "monte carlo") -> MonteCarloStats:
    """Fly ``runs`` seeded closed-loop flights of a plan and summarize them.

    Parameters
    ----------
    result : PlanResult
        An optimal plan.
    runs : int
        Number of flights (run k uses the disturbance streams of (seed, k)).
    seed : int
    disturbances : Disturbances, optional
        Default none (every run is then the same).
    plant : {"linear", "nonlinear"}
        Ignored when ``simulator`` is given.
    simulator : Simulator, optional
        Reuse a prepared simulator (plan, plant and controller).
    dt, gain, weights, plant_options
        As for :class:`cvxavoid.flight.simulation.Simulator`.
    safety_distance : float, optional
        r for the loss of separation (default: the plan's scenario's).
    batch : int
        Flights integrated together.
    progress : bool or None
        Progress bar on stderr: None = only when stderr is a terminal.
    label : str
        Progress-bar label.

    Returns
    -------
    MonteCarloStats
    """
    if runs < 1:
        raise ValueError(f"runs: must be >= 1, got {runs!r}")
    t0 = time.perf_counter()
    sim = simulator or Simulator(result, plant, weights=weights, gain=gain, dt=dt,
                                 plant_options=plant_options)
    r = sim.scenario.safety_distance if safety_distance is None else float(safety_distance)
    parts = []
    with ProgressBar(runs, label, enabled=progress) as bar:
        for start in range(0, runs, batch):
            n = min(batch, runs - start)

            def tick(frac: float, start: int = start, n: int = n) -> None:
                bar.update(start + frac * n)

            parts.append(sim.run(n, closed_loop=True, disturbances=disturbances, seed=seed,
                                 first_run=start, keep=False,
                                 progress=tick if bar.enabled else None))
    cat = {k: np.concatenate([getattr(p, k) for p in parts])
           for k in ("min_separation", "max_deviation", "max_attitude", "saturated_fraction")}
    return MonteCarloStats.from_runs(cat["min_separation"], cat["max_deviation"],
                                     cat["max_attitude"], cat["saturated_fraction"], r=r,
                                     seed=seed, plant=sim.plant.kind,
                                     elapsed=time.perf_counter() - t0)


def quantile_upper_bound(samples: np.ndarray, q: float, confidence: float | None = 0.9) -> float:
    """An estimate of the q-quantile of the samples' distribution.

    With ``confidence`` None: the empirical quantile (``np.quantile``, method "higher").
    Otherwise the smallest order statistic ``x_(k)`` with ``P(Q_q <= x_(k)) >= confidence``,
    i.e. ``P(Binomial(n, q) < k) >= confidence`` (distribution-free); the sample maximum if
    n is too small for that confidence.
    """
    x = np.sort(np.asarray(samples, dtype=float))
    if not 0.0 < q < 1.0:
        raise ValueError(f"quantile: must be in (0, 1), got {q!r}")
    if confidence is None:
        return float(np.quantile(x, q, method="higher"))
    from scipy.stats import binom

    n = len(x)
    k = np.arange(1, n + 1)
    ok = np.flatnonzero(binom.cdf(k - 1, n, q) >= confidence)
    return float(x[ok[0]] if len(ok) else x[-1])


@dataclass
class MarginDesign:
    """A plan with a quantile safety margin and the evidence for it.

    Attributes
    ----------
    quantile, confidence : float
        Target fraction of flights that keep r, and the confidence of the quantile bound.
    margin : float
        Added to r for planning (m).
    safety_distance, planned_safety_distance : float
        r and r + margin (m).
    plan : PlanResult
        The plan made with r + margin.
    nominal : MonteCarloStats
        Pilot flights of the plan made with r itself.
    calibration : list of MonteCarloStats
        Flights of each inflated plan the margin was re-estimated on.
    validation : MonteCarloStats
        Independent flights (seed + VALIDATION_SEED_OFFSET) of the final plan, judged
        against r.
    """

    quantile: float
    confidence: float | None
    margin: float
    safety_distance: float
    planned_safety_distance: float
    plan: PlanResult
    nominal: MonteCarloStats
    calibration: list[MonteCarloStats]
    validation: MonteCarloStats

    @property
    def met(self) -> bool:
        """The validation flights keep r in at least the target fraction."""
        return self.validation.loss_of_separation_fraction <= 1.0 - self.quantile + 1e-12

    def to_dict(self) -> dict:
        """JSON-friendly dict."""
        return {
            "quantile": self.quantile, "confidence": self.confidence, "margin": self.margin,
            "safety_distance": self.safety_distance,
            "planned_safety_distance": self.planned_safety_distance, "met": self.met,
            "plan_status": self.plan.status, "plan_cost": self.plan.cost,
            "nominal": self.nominal.to_dict(),
            "calibration": [c.to_dict() for c in self.calibration],
            "validation": self.validation.to_dict(),
        }


def plan_with_margin(scenario: Scenario, *, quantile: float = 0.95,
                     confidence: float | None = 0.9, runs: int = 100,
                     validation_runs: int | None = None, seed: int = 0,
                     disturbances: Disturbances | None = None, plant: str = "linear",
                     planner: Callable[[Scenario], PlanResult] | None = None,
                     max_iterations: int = 3, dt: float = DEFAULT_DT, gain: str = "finite",
                     weights: TrackingWeights | None = None, plant_options: dict | None = None,
                     progress: bool | None = None) -> MarginDesign:
    """Plan with r inflated by a tracking-error quantile so the closed loop keeps r.

    Parameters
    ----------
    scenario : Scenario
        The encounter with the true safety distance r (for the nonlinear plant give it its
        attitude limit: :func:`cvxavoid.flight.simulation.flight_scenario`).
    quantile : float
        Target fraction of flights that keep r (e.g. 0.95).
    confidence : float or None
        Confidence of the quantile's upper bound (:func:`quantile_upper_bound`).
    runs, validation_runs : int
        Flights per calibration round and for the validation (default ``runs``).
    seed : int
        Calibration seed; validation uses ``seed + VALIDATION_SEED_OFFSET``.
    disturbances : Disturbances
    plant : {"linear", "nonlinear"}
    planner : callable, optional
        ``Scenario -> PlanResult``; default :func:`cvxavoid.api.plan`.
    max_iterations : int
        Rounds of re-estimating the margin on the inflated plan.
    dt, gain, weights, plant_options, progress
        As for :func:`monte_carlo`.

    Returns
    -------
    MarginDesign

    Raises
    ------
    ValueError
        If a plan is not optimal (for example infeasible with the inflated r).
    """
    if planner is None:
        from cvxavoid.api import plan as planner
    r = float(scenario.safety_distance)
    sim_kw = {"dt": dt, "gain": gain, "weights": weights, "plant_options": plant_options}
    mc_kw = {"seed": seed, "disturbances": disturbances, "progress": progress}

    def planned(rr: float) -> PlanResult:
        res = planner(scenario.replace(safety_distance=rr))
        if res.status != "optimal":
            raise ValueError(f"safety_distance {rr:g} m: the plan is {res.status}"
                             + (f" ({res.message})" if res.message else ""))
        return res

    def fly(res: PlanResult, n: int, label: str, **kw) -> MonteCarloStats:
        sim = Simulator(res, plant, **sim_kw)
        return monte_carlo(res, runs=n, simulator=sim, safety_distance=r, label=label,
                           **(mc_kw | kw))

    nominal_plan = planned(r)
    nominal = fly(nominal_plan, runs, "nominal plan")
    margin = quantile_upper_bound(nominal.max_deviation, quantile, confidence)
    calibration: list[MonteCarloStats] = []
    res = nominal_plan
    for it in range(max_iterations):
        res = planned(r + margin)
        stats = fly(res, runs, f"margin {margin:.3g} m")
        calibration.append(stats)
        need = quantile_upper_bound(stats.max_deviation, quantile, confidence)
        if need <= margin:
            break
        if it + 1 < max_iterations:
            margin = need
    validation = fly(res, validation_runs or runs, "validation",
                     seed=seed + VALIDATION_SEED_OFFSET)
    return MarginDesign(quantile, confidence, float(margin), r, r + float(margin), res, nominal,
                        calibration, validation)


@dataclass
class Study:
    """Open- and closed-loop flights of one plan, and Monte Carlo statistics for several runs.

    Attributes
    ----------
    plan : PlanResult
    open_loop, closed_loop : SimulationResult
        Run 0 of the seed, same disturbances, without and with the LQR feedback.
    stats : MonteCarloStats or None
        Closed-loop statistics when more than one run was asked for.
    disturbances : Disturbances
    settings : dict
        Plant, integrator, dt, gain kind, seed and runs.
    planned_input_excess : float
        Largest excess of the planned input polynomial over the input limits (N; the planner
        bounds the inputs at the LG points only).
    """

    plan: PlanResult
    open_loop: SimulationResult
    closed_loop: SimulationResult
    stats: MonteCarloStats | None
    disturbances: Disturbances
    settings: dict
    planned_input_excess: float = 0.0

    def to_dict(self) -> dict:
        """The ``simulate`` JSON: flat headline keys plus the details."""
        ol, cl = self.open_loop, self.closed_loop
        r = self.plan.scenario.safety_distance
        out = {
            "scenario": self.plan.scenario.name, "status": self.plan.status,
            "plant": self.settings["plant"], "safety_distance": r,
            "attitude_limit": self.plan.scenario.attitude_limit,
            "open_loop_max_deviation": ol.max_deviation,
            "open_loop_max_deviation_time": ol.max_deviation_time,
            "open_loop_min_separation": ol.min_separation,
            "closed_loop_max_deviation": cl.max_deviation,
            "closed_loop_max_deviation_time": cl.max_deviation_time,
            "closed_loop_min_separation": cl.min_separation,
            "closed_loop_min_separation_time": cl.min_separation_time,
            "closed_loop_max_attitude": cl.max_attitude,
            "closed_loop_saturated_fraction": cl.saturated_fraction,
            "planned_min_separation": self.plan.min_separation,
            "planned_input_excess": self.planned_input_excess,
            "plan_cost": self.plan.cost, "side": self.plan.side,
            "runs": self.settings["runs"], "seed": self.settings["seed"],
            "integrator": self.settings["integrator"], "dt": self.settings["dt"],
            "gain": self.settings["gain"],
            "disturbances": _describe_disturbances(self.disturbances),
        }
        if self.stats is not None:
            s = self.stats.to_dict()
            for k in ("min_separation_p5", "min_separation_median", "min_separation_min",
                      "loss_of_separation_fraction", "tracking_error", "max_attitude_p95",
                      "saturated_fraction_mean"):
                out[k] = s[k]
            out["monte_carlo_time"] = s["elapsed"]
        return _finite(out)

    def summary(self) -> str:
        """A few human-readable lines."""
        sc = self.plan.scenario
        r = sc.safety_distance
        ol, cl = self.open_loop, self.closed_loop
        lim = "unbounded" if sc.attitude_limit is None else f"|phi|, |theta| <= {sc.attitude_limit:g} rad"
        lines = [f"{sc.name or 'scenario'}: {self.settings['plant']} plant, "
                 f"{self.settings['integrator']} (dt {self.settings['dt']:g} s), "
                 f"{self.settings['gain']}-horizon LQR; plan attitude {lim}",
                 f"  disturbances: {_disturbance_text(self.disturbances)}",
                 f"  open loop:   max deviation from the plan {ol.max_deviation:.4g} m "
                 f"(t = {ol.max_deviation_time:.2f} s), min separation {ol.min_separation:.4f} m",
                 f"  closed loop: max deviation from the plan {cl.max_deviation:.4g} m "
                 f"(t = {cl.max_deviation_time:.2f} s), min separation {cl.min_separation:.4f} m "
                 f"at t = {cl.min_separation_time:.2f} s (r = {r:g} m, "
                 f"{cl.min_separation / r:.4f} r)"]
        if self.planned_input_excess > 1e-9:
            lines.append(f"  note: the planned input exceeds its limits by up to "
                         f"{self.planned_input_excess:.3g} N between the LG points; the flight "
                         "saturates there (plan with --attitude-limit to avoid it)")
        if self.stats is not None:
            s = self.stats
            te = s.tracking_error
            lines.append(f"  monte carlo: {s.runs} runs (seed {s.seed}), min separation p5 "
                         f"{s.min_separation_p5:.4f} m, median {s.min_separation_median:.4f} m, "
                         f"loss of separation in {100 * s.loss_of_separation_fraction:.1f} % of runs")
            lines.append(f"  tracking error p50 {te['p50']:.3g} m, p95 {te['p95']:.3g} m, "
                         f"max {te['max']:.3g} m ({s.elapsed:.1f} s)")
        lowest = min(cl.min_separation, self.stats.min_separation_min if self.stats else math.inf)
        if lowest < r * (1.0 - SEPARATION_RTOL) and self.plan.min_separation <= r * (1.0 + 1e-3):
            lines.append(f"  note: the plan passes at r itself ({self.plan.min_separation:.4f} m: a "
                         "minimum-cost plan touches the keep-out), so any tracking error toward the "
                         f"intruder is a loss of separation, here by up to {1e3 * (r - lowest):.3g} mm;"
                         " plan_with_margin() inflates r to keep it in a chosen fraction of flights")
        return "\n".join(lines)


def _describe_disturbances(d: Disturbances) -> dict:
    out: dict = {"noise": None, "wind": None, "initial_offset": d.initial_offset}
    if d.noise is not None:
        out["noise"] = {k: getattr(d.noise, k) for k in ("position", "velocity", "angle", "rate")}
    if d.wind is not None:
        w = d.wind
        out["wind"] = {"speed": w.speed, "direction": w.direction, "gust_sigma": w.sigma,
                       "gust_time": w.gust_time}
    return out


def _disturbance_text(d: Disturbances) -> str:
    parts = []
    if d.noise is not None and d.noise.active:
        parts.append(f"measurement noise {d.noise.position:g} m / {d.noise.velocity:g} m/s / "
                     f"{d.noise.angle:g} rad / {d.noise.rate:g} rad/s")
    if d.wind is not None:
        where = "random direction" if d.wind.direction is None else f"toward {d.wind.direction:g} deg"
        parts.append(f"wind {d.wind.speed:g} m/s ({where}) + gusts {d.wind.sigma:g} m/s")
    if d.initial_offset is not None or (d.initial_sigma is not None and d.initial_sigma.active):
        parts.append("initial offset")
    return ", ".join(parts) or "none"


def run_study(result: PlanResult, *, plant: str = "linear", disturbances: Disturbances | None = None,
              runs: int = 1, seed: int = 0, integrator: str = "rk4", dt: float = DEFAULT_DT,
              gain: str = "finite", weights: TrackingWeights | None = None,
              plant_options: dict | None = None, progress: bool | None = None) -> Study:
    """Fly a plan open and closed loop (run 0 of ``seed``) and, for ``runs > 1``, Monte Carlo.

    Parameters are those of :class:`cvxavoid.flight.simulation.Simulator` and :func:`monte_carlo`;
    the Monte Carlo flights use fixed-step RK4.
    """
    if runs < 1:
        raise ValueError(f"runs: must be >= 1, got {runs!r}")
    dist = disturbances or Disturbances()
    sim = Simulator(result, plant, weights=weights, gain=gain, dt=dt, plant_options=plant_options)
    ol = sim.fly(closed_loop=False, disturbances=dist, seed=seed, integrator=integrator)
    cl = sim.fly(closed_loop=True, disturbances=dist, seed=seed, integrator=integrator)
    stats = None
    if runs > 1:
        stats = monte_carlo(result, runs=runs, seed=seed, disturbances=dist, simulator=sim,
                            progress=progress)
    settings = {"plant": sim.plant.kind, "integrator": integrator, "dt": sim.dt, "gain": gain,
                "seed": seed, "runs": runs}
    return Study(result, ol, cl, stats, dist, settings, sim.reference_input_excess)
