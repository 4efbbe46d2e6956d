"""Figures of a planned encounter (in the style of the paper's Figs. 6-7).

:func:`plot_plan` draws one :class:`~cvxavoid.result.PlanResult` in three panels:

(a) plan view (x-y, equal aspect) for a lateral maneuver, or a side view (along-track distance
    vs altitude, the vertical plane of the route) for a vertical one: planned route, planned
    own track, intruder tracks with direction arrows, the positions at t = 0, and the closest
    approach of the plan (intruder's safety circle, own position, the distance between them);
(b) the deviation from the planned route in the maneuver channel vs time, with each
    intruder's keep-out band for that channel and the conflict windows (planned route within r)
    shaded;
(c) the separation from every intruder vs time, planned route dashed and plan solid, the
    safety distance r and the minimum annotated.

matplotlib is imported inside the functions, so ``import cvxavoid`` does not pull it in.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvxavoid.encounter.geometry import keepout, relative_tracks
from cvxavoid.files import atomic_write

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from cvxavoid.result import PlanResult

__all__ = ["plot_plan", "plot_simulation", "plot_relative", "plot_fleet", "animate_fleet", "save_figure"]

#: Samples of the dense time grid the curves are drawn on.
PLOT_SAMPLES = 2401
#: Resolution of saved figures (dots per inch).
DPI = 120

_OWN = "C0"
_ROUTE = "0.45"
_INTRUDER_COLORS = ("C3", "C1", "C2", "C4", "C5", "C6", "C8", "C9")
_AXIS = {"lateral": 1, "vertical": 2}
#: Decimals of every separation the figure prints (callouts and subtitle agree).
_SEP_DECIMALS = 4
_CHANNEL_LABEL = {1: "lateral deviation (m, + = left)", 2: "vertical deviation (m, + = up)"}


def _intruder_color(i: int) -> str:
    return _INTRUDER_COLORS[i % len(_INTRUDER_COLORS)]


class _View:
    """Projection of world points onto the 2-D coordinates of panel (a)."""

    def __init__(self, result: PlanResult) -> None:
        frame = result.frame
        self.side = result.maneuver == "vertical"
        self.origin = frame.p0
        self.along, self.left = frame.axes[0], frame.axes[1]
        if self.side:
            self.labels = ("along-track distance (m)", "altitude z (m)")
            self.title = "(a) side view: vertical plane of the planned route"
            self.offset_name = "lateral offset"
        else:
            self.labels = ("x (m)", "y (m)")
            self.title = "(a) plan view"
            self.offset_name = "\u0394z"

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) view coordinates."""
        p = np.asarray(p, dtype=float)
        if self.side:
            return np.stack([(p - self.origin) @ self.along, p[..., 2]], axis=-1)
        return p[..., :2]

    def out_of_plane(self, p: np.ndarray, q: np.ndarray) -> float:
        """Offset of ``q`` from ``p`` normal to the view plane (m)."""
        d = np.asarray(q, dtype=float) - np.asarray(p, dtype=float)
        return float(d @ self.left) if self.side else float(d[2])


def _closest(result: PlanResult, t: np.ndarray, seps: np.ndarray) -> list[tuple[int, float, float]]:
    """Per intruder (intruder, time, distance) of the closest approach, the overall one first.

    The overall minimum is the result's continuous-time one; the others come from the dense
    grid (distances from the verification where it has them).
    """
    n = seps.shape[0]
    if n == 0:
        return []
    ver = result.verification
    exact = (ver is not None and len(ver.separations) == n
             and math.isfinite(result.min_separation_time))
    out = []
    for k in range(n):
        j = int(np.argmin(seps[k]))
        out.append((k, float(t[j]), float(ver.separations[k]) if exact else float(seps[k, j])))
    first = int(np.argmin([d for _, _, d in out]))
    if exact:
        out[first] = (first, float(result.min_separation_time), float(result.min_separation))
    return [out[first]] + [c for i, c in enumerate(out) if i != first]


def _conflict_windows(result: PlanResult) -> list[tuple[int, float, float]]:
    """Per intruder, the time window in which the planned route is within r of it."""
    r, T = result.scenario.safety_distance, result.scenario.horizon
    out = []
    for i, tr in enumerate(relative_tracks(result.scenario, result.frame)):
        a, b, c = float(tr.w @ tr.w), 2.0 * float(tr.q0 @ tr.w), float(tr.q0 @ tr.q0) - r * r
        if a == 0.0:
            if c < 0.0:
                out.append((i, 0.0, T))
            continue
        disc = b * b - 4.0 * a * c
        if disc <= 0.0:
            continue
        lo, hi = (-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)
        lo, hi = max(lo, 0.0), min(hi, T)
        if hi > lo:
            out.append((i, lo, hi))
    return out


def _arrows(ax: Axes, xy: np.ndarray, color: str, span: float, fractions=(0.3, 0.7)) -> None:
    """Direction arrows along a polyline (skipped where it barely moves in this view)."""
    n = len(xy)
    step = max(n // 100, 1)
    for f in fractions:
        j = min(int(f * (n - 1)), n - 1 - step)
        a, b = xy[j], xy[j + step]
        if np.hypot(*(b - a)) < 1e-6 * span:
            continue
        ax.annotate("", xy=tuple(b), xytext=tuple(a), zorder=4,
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 0, "mutation_scale": 18})


def _quiet_corner(ax: Axes, x: np.ndarray, y: np.ndarray, size=(0.45, 0.42)) -> str:
    """The legend corner of ``ax`` that covers the fewest of the points (x, y) (data)."""
    lo_x, hi_x = ax.get_xlim()
    lo_y, hi_y = ax.get_ylim()
    u = (np.asarray(x, dtype=float) - lo_x) / (hi_x - lo_x)
    v = (np.asarray(y, dtype=float) - lo_y) / (hi_y - lo_y)
    w, h = size
    best, best_n = "upper right", None
    for loc in ("upper right", "upper left", "lower left", "lower right"):
        in_u = (u >= 1 - w) if "right" in loc else (u <= w)
        in_v = (v >= 1 - h) if "upper" in loc else (v <= h)
        n = int(np.count_nonzero(in_u & in_v & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)))
        if best_n is None or n < best_n:
            best, best_n = loc, n
    return best


def _label_side(data: _Data, xy: np.ndarray, dy: float) -> dict:
    """annotate() keywords that put a label beside ``xy``, inward from the right edge."""
    right = xy[0] > data.lo[0] + 0.8 * (data.hi[0] - data.lo[0])
    return {"xytext": (-6 if right else 6, dy), "textcoords": "offset points",
            "ha": "right" if right else "left"}


def _panel_tracks(ax: Axes, result: PlanResult, data: _Data) -> None:
    from matplotlib.patches import Circle

    scenario, view = result.scenario, data.view
    own_xy, span = data.own_xy, data.span
    ax.plot(*data.route_xy.T, "--", color=_ROUTE, lw=1.4, label="planned route", zorder=2)
    if result.status == "optimal":
        label = "own UAV, plan" + ("" if result.conflict else " (= route: no conflict)")
        ax.plot(*own_xy.T, "-", color=_OWN, lw=2.0, label=label, zorder=3)
    else:
        ax.text(0.02, 0.03, f"{result.status.replace('_', ' ')}: no plan, the planned route is "
                "shown", transform=ax.transAxes, fontsize=9, color="C3", va="bottom")
    _arrows(ax, own_xy, _OWN, span)
    ax.plot(*own_xy[0], "o", color=_OWN, ms=7, zorder=5)
    ax.annotate("own, t = 0", own_xy[0], color=_OWN, fontsize=8.5,
                **_label_side(data, own_xy[0], -12))

    for i, intr in enumerate(scenario.intruders):
        c = _intruder_color(i)
        xy = data.intruder_xy[i]
        ax.plot(*xy.T, "-", color=c, lw=1.6, label=f"intruder {i + 1}", zorder=2)
        _arrows(ax, xy, c, span)
        ax.plot(*xy[0], "o", color=c, ms=7, zorder=5)
        text = f"intruder {i + 1}, t = 0"
        if np.hypot(*(xy[-1] - xy[0])) < 1e-3 * span:
            speed = float(np.linalg.norm(intr.v))
            if speed == 0.0:
                text += " (hovering)"
            elif view.side:
                into = float(intr.v @ view.left) > 0
                text += f"\n(moves {'into' if into else 'out of'} the page, {speed:.3g} m/s)"
            else:
                text += f"\n(moves vertically, {speed:.3g} m/s)"
        ax.annotate(text, xy[0], color=c, fontsize=8.5, **_label_side(data, xy[0], 6))

    r = scenario.safety_distance
    for n, (k, tk, dk) in enumerate(data.closest):
        p_own = result.position_at(np.array([tk]))[0]
        a, b = view(p_own), view(scenario.intruders[k].at(tk))
        off = view.out_of_plane(p_own, scenario.intruders[k].at(tk))
        c = _intruder_color(k)
        label = None
        if n == 0:
            label = f"r = {r:g} m at closest approach" + (" (each intruder)" if
                                                           len(data.closest) > 1 else "")
        ax.add_patch(Circle(tuple(b), r, fill=False, ls=":", lw=1.2, ec=c, zorder=3, label=label))
        if abs(off) < r:
            # the safety sphere cut by the view plane: the disc the own UAV must stay out of
            rho = math.sqrt(r * r - off * off)
            sec = None
            if abs(off) > 1e-3 * r:
                sec = f"sphere section, {view.offset_name} {off:+.1f} m"
            ax.add_patch(Circle(tuple(b), rho, fc=c, ec=c if sec else "none", alpha=0.15, lw=1.0,
                                zorder=1, label=sec))
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="k", lw=1.0, zorder=4)
        ax.plot(*a, "o", mfc="white", mec=_OWN, mew=1.8, ms=7, zorder=6)
        ax.plot(*b, "o", mfc="white", mec=c, mew=1.8, ms=7, zorder=6)
        text = f"{dk:.{_SEP_DECIMALS}f} m\nt = {tk:.1f} s"
        if abs(off) > 1e-2 * r:
            text += f"\n({view.offset_name} {off:+.1f} m)"
        # outside the safety circle, on the side the own UAV passes, growing away from it, so
        # that callouts of different intruders do not cover each other or their circles
        u = a - b
        u = u / (np.hypot(*u) or 1.0)
        if np.hypot(*u) == 0.0:
            u = np.array([0.0, -1.0])
        at = b + 1.6 * r * u
        ha = "left" if u[0] > 0.3 else "right" if u[0] < -0.3 else "center"
        va = "bottom" if u[1] > 0.3 else "top" if u[1] < -0.3 else "center"
        if data.aspect > 1.8:  # a wide, low panel: beside the circle, at the own UAV's height
            toward = 1.0 if u[0] > 0 else -1.0
            at = np.array([b[0] + 1.6 * r * toward, a[1]])
            ha, va = ("left" if toward > 0 else "right"), "center"
        ax.annotate(text, tuple((a + b) / 2), xytext=tuple(at), textcoords="data",
                    fontsize=9 if n == 0 else 8, zorder=7, ha=ha, va=va,
                    arrowprops={"arrowstyle": "-", "color": "0.45", "lw": 0.8},
                    bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.6", "alpha": 0.9})

    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(view.labels[0])
    ax.set_ylabel(view.labels[1])
    ax.set_title(view.title, loc="left", fontsize=10.5)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)


def _shade_windows(ax: Axes, windows: list[tuple[int, float, float]], label: bool) -> None:
    for n, (_, lo, hi) in enumerate(windows):
        ax.axvspan(lo, hi, color="0.5", alpha=0.13, lw=0,
                   label="conflict window (route within r)" if label and n == 0 else None)


def _panel_deviation(ax: Axes, result: PlanResult, data: _Data) -> None:
    scenario = result.scenario
    axis = data.axis
    r, T = scenario.safety_distance, scenario.horizon
    _shade_windows(ax, data.windows, True)
    px, py = [data.t], [data.dev[:, axis]]
    band = [0.0]  # the keep-out bands' extent, kept inside the axis limits
    for i, track in enumerate(relative_tracks(scenario, result.frame)):
        ko = keepout(track, i, axis, r, T)
        if ko is None:
            continue
        tk = np.linspace(ko.t_in, ko.t_out, 400)
        c = _intruder_color(i)
        lower, upper = ko.bound(tk, -1), ko.bound(tk, 1)
        band += [float(lower.min()), float(upper.max())]
        ax.fill_between(tk, lower, upper, color=c, alpha=0.2, lw=0,
                        label=f"keep-out, intruder {i + 1} ({result.maneuver} channel)")
        # the edges are the two sides' linear bounds (and let the legend avoid the band)
        ax.plot(np.r_[tk, tk[::-1]], np.r_[lower, upper[::-1]], color=c, lw=0.8, alpha=0.7)
        for f in np.linspace(0.0, 1.0, 25):  # the band's interior, for the legend placement
            px.append(tk)
            py.append(lower + f * (upper - lower))
    ax.axhline(0.0, color=_ROUTE, ls="--", lw=1.2, label="planned route")
    d = data.dev[:, axis]
    if result.status == "optimal":
        ax.plot(data.t, d, color=_OWN, lw=1.8, label="plan")
    lo, hi = min(float(d.min()), min(band)), max(float(d.max()), max(band))
    pad = max(0.3 * (hi - lo), 0.4 * r if result.status == "optimal" else 1.3 * r)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlim(0.0, T)
    if result.status == "optimal" and not result.conflict:
        ax.text(0.5, 0.3, "no conflict: no maneuver", transform=ax.transAxes, ha="center",
                fontsize=9, color="0.35")
    ax.set_ylabel(_CHANNEL_LABEL[axis])
    ax.set_title(f"(b) {result.maneuver} deviation from the planned route", loc="left",
                 fontsize=10.5)
    ax.grid(True, alpha=0.3)
    ax.legend(loc=_quiet_corner(ax, np.concatenate(px), np.concatenate(py)), fontsize=8,
              framealpha=0.9)


def _panel_separation(ax: Axes, result: PlanResult, data: _Data) -> None:
    r, T = result.scenario.safety_distance, result.scenario.horizon
    t, seps, planned = data.t, data.seps, data.planned
    _shade_windows(ax, data.windows, False)
    for i in range(seps.shape[0]):
        c = _intruder_color(i)
        lab = f"intruder {i + 1}"
        ax.plot(t, planned[i], "--", color=c, lw=1.2, alpha=0.85,
                label=f"{lab}, planned route (min {planned[i].min():.2f} m)")
        if result.status == "optimal":
            ax.plot(t, seps[i], "-", color=c, lw=1.8, label=f"{lab}, plan")
    ax.axhline(r, color="k", ls=":", lw=1.2, label=f"r = {r:g} m")
    if seps.shape[0] == 0:
        ax.text(0.5, 0.7, "no intruders", transform=ax.transAxes, ha="center", fontsize=9,
                color="0.35")
    top = max(float(np.max(planned)) if planned.size else 0.0, 2.0 * r)
    annotate = data.closest if len(data.closest) <= 3 else data.closest[:1]
    px = [np.tile(t, 2 * seps.shape[0]), t]
    py = [seps.ravel(), planned.ravel(), np.full(len(t), r)]
    for n, (k, tk, dk) in enumerate(data.closest):
        ax.plot([tk], [dk], "o", mfc="white", mec=_intruder_color(k), mew=1.8, ms=7, zorder=5)
        if (k, tk, dk) not in annotate:
            continue
        # text above the point (inside the V of the encounter), stacked if several
        x_text = float(np.clip(tk, 0.15 * T, 0.85 * T))
        y_text = dk + (0.25 + 0.1 * n) * top
        ax.annotate(f"min {dk:.{_SEP_DECIMALS}f} m at t = {tk:.1f} s" + (f" (intruder {k + 1})" if
                                                             len(data.closest) > 1 else ""),
                    (tk, dk), xytext=(x_text, y_text), textcoords="data", fontsize=9, zorder=6,
                    ha="center", va="bottom",
                    arrowprops={"arrowstyle": "->", "color": "0.25", "lw": 1.0},
                    bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.6"})
        px.append(x_text + np.linspace(-0.15, 0.15, 30) * T)
        py.append(np.full(30, y_text + 0.03 * top))
    ax.set_ylim(0.0, 1.05 * top)
    ax.set_xlim(0.0, T)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("separation (m)")
    ax.set_title("(c) separation from the intruders (continuous time)", loc="left",
                 fontsize=10.5)
    ax.grid(True, alpha=0.3)
    ax.legend(loc=_quiet_corner(ax, np.concatenate(px), np.concatenate(py)), fontsize=8,
              framealpha=0.9)


def _titles(result: PlanResult, title: str | None) -> tuple[str, str]:
    scenario = result.scenario
    name = scenario.name or "scenario"
    if title is None:
        if result.status == "optimal":
            if result.conflict:
                sides = ", ".join("-" if s is None else s for s in result.side)
                # a free maneuver chooses no side: say where it went round (as its summary does)
                what = ("passes mostly on the" if result.maneuver == "free"
                        else f"side{'s' if len(result.side) > 1 else ''}:")
                title = (f"{name}: optimal, J = {result.cost:.6g}, {result.maneuver} maneuver, "
                         f"{what} {sides}")
            else:
                title = f"{name}: optimal, no conflict (planned route, J = 0)"
        else:
            title = f"{name}: {result.status.upper().replace('_', ' ')}"
            if result.message:
                title += f" - {result.message}"
    parts = [f"r = {scenario.safety_distance:g} m", f"T = {scenario.horizon:g} s"]
    if math.isfinite(result.min_separation):
        what = "plan" if result.status == "optimal" else "planned route"
        parts.append(f"min separation of the {what} {result.min_separation:.{_SEP_DECIMALS}f} m at "
                     f"t = {result.min_separation_time:.2f} s")
    if result.status == "optimal" and result.verification is not None:
        parts.append("verified" if result.verification.ok else "VERIFICATION FAILED")
    parts.append(f"solver {result.solver}")
    return title, ", ".join(parts)


class _Data:
    """Everything the panels draw, sampled once on a dense time grid."""

    def __init__(self, result: PlanResult) -> None:
        scenario = result.scenario
        self.t = t = np.linspace(0.0, scenario.horizon, PLOT_SAMPLES)
        self.axis = _AXIS.get(result.maneuver, 1)
        self.dev = result.deviation_at(t)
        own = result.frame.to_world(t, self.dev)
        route = result.frame.route(t)
        intr = [x.at(t) for x in scenario.intruders]
        n = len(intr)
        def distances(track: np.ndarray) -> np.ndarray:
            return np.array([np.linalg.norm(track - p, axis=1) for p in intr]).reshape(n, len(t))

        self.seps, self.planned = distances(own), distances(route)
        self.closest = _closest(result, t, self.seps)
        self.windows = _conflict_windows(result)
        self.view = view = _View(result)
        self.route_xy, self.own_xy = view(route), view(own)
        self.intruder_xy = [view(p) for p in intr]
        r = scenario.safety_distance
        pts = [self.route_xy, self.own_xy, *self.intruder_xy]
        pts += [view(scenario.intruders[k].at(tk))[None, :] + s * r
                for k, tk, _ in self.closest for s in (-1.0, 1.0)]
        allpts = np.vstack(pts)
        self.lo, self.hi = lo, hi = allpts.min(axis=0), allpts.max(axis=0)
        self.span = float(np.max(hi - lo)) or 1.0
        ext = np.maximum(hi - lo, 1e-9 * self.span)
        #: width / height of panel (a)'s data
        self.aspect = float(ext[0] / ext[1])


def plot_plan(result: PlanResult, path: str | os.PathLike[str] | None = None, *,
              title: str | None = None) -> Figure:
    """Draw a planned encounter: tracks, deviation and separation (three panels).

    Parameters
    ----------
    result : PlanResult
        A result of :func:`cvxavoid.api.plan` (it must carry its scenario and route frame).
        Any status: an infeasible or failed result shows the planned route and says so in the
        title; a result without conflict shows the route as the plan.
    path : str or os.PathLike, optional
        Save the figure there (atomically: a temporary file in the same directory, then
        ``os.replace``). The format follows the suffix if matplotlib knows it, else PNG;
        raster formats at 120 dpi.
    title : str, optional
        Replaces the first title line (default: scenario name, status, cost and sides).

    Returns
    -------
    matplotlib.figure.Figure
        Three axes, in this order: (a) plan view (lateral maneuver; x-y) or side view
        (vertical maneuver; along-track distance vs altitude), (b) deviation in the maneuver
        channel vs time, (c) separation vs time. Panel (a) is on the left, or across the top
        when the encounter is much wider than tall. Without ``path`` the figure is created
        through pyplot (``plt.show()`` displays it; close it when done); with ``path`` it is
        a standalone Agg figure that needs no display and is not registered with pyplot.

    Raises
    ------
    ValueError
        If ``result`` has no scenario or route frame attached.
    """
    if result.scenario is None or result.frame is None:
        raise ValueError("plot_plan needs a PlanResult from cvxavoid.api.plan "
                         "(with its scenario and route frame attached)")
    data = _Data(result)
    if data.aspect > 1.8:
        # wide encounter: (a) across the top, (b) and (c) side by side below
        h_a = float(np.clip(12.9 / data.aspect, 2.4, 4.6))
        height = h_a + 5.4
        fig = _new_figure(path is None, figsize=(14.0, height))
        gs = fig.add_gridspec(2, 2, height_ratios=(h_a, 3.6), hspace=1.6 / (height - 1.2),
                              wspace=0.18, left=0.06, right=0.985, bottom=0.55 / height,
                              top=1 - 1.05 / height)
        ax_a = fig.add_subplot(gs[0, :])
        ax_b = fig.add_subplot(gs[1, 0])
        ax_c = fig.add_subplot(gs[1, 1], sharex=ax_b)
        ax_b.set_xlabel("time t (s)")
        sub_y = 1 - 0.62 / height
    else:
        fig = _new_figure(path is None, figsize=(14.0, 7.6))
        gs = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.05), hspace=0.32, wspace=0.2,
                              left=0.06, right=0.98, bottom=0.08, top=0.88)
        ax_a = fig.add_subplot(gs[:, 0])
        ax_b = fig.add_subplot(gs[0, 1])
        ax_c = fig.add_subplot(gs[1, 1], sharex=ax_b)
        ax_b.tick_params(labelbottom=False)
        sub_y = 0.925
    _panel_tracks(ax_a, result, data)
    _panel_deviation(ax_b, result, data)
    _panel_separation(ax_c, result, data)
    line1, line2 = _titles(result, title)
    fig.suptitle(line1, fontsize=13, y=1 - 0.12 / fig.get_figheight())
    fig.text(0.5, sub_y, line2, ha="center", va="center", fontsize=9.5, color="0.3")
    if path is not None:
        save_figure(fig, path)
    return fig


def _new_figure(pyplot: bool, **kw) -> Figure:
    if pyplot:
        import matplotlib.pyplot as plt

        return plt.figure(**kw)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = DPI) -> Path:
    """Save ``fig`` atomically (temporary file in the same directory, then ``os.replace``).

    The format follows the suffix of ``path`` if matplotlib supports it, else PNG.
    Returns the path written.
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in fig.canvas.get_supported_filetypes():
        fmt = "png"
    return atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, dpi=dpi), binary=True)


# ---------------------------------------------------------------------------------- flights
_OPTIMAL, _OPEN, _CLOSED = "C0", "C3", "C2"


def plot_simulation(study, path: str | os.PathLike[str] | None = None, *,
                    title: str | None = None) -> Figure:
    """Fig. 7-like figure of a flown plan: optimal, open-loop and closed-loop flights.

    Parameters
    ----------
    study : cvxavoid.flight.montecarlo.Study
        From :func:`cvxavoid.flight.montecarlo.run_study` (plan, open- and closed-loop flights,
        optional Monte Carlo statistics).
    path : str or os.PathLike, optional
        Save the figure there (atomically, as :func:`plot_plan`).
    title : str, optional
        Replaces the first title line.

    Returns
    -------
    matplotlib.figure.Figure
        Axes in this order: (a) deviation from the planned route in the maneuver channel vs
        time (optimal, open loop, closed loop), (b) distance from the planned optimal position
        vs time (log scale), (c) separation from the intruders vs time with r, and, when the
        study has Monte Carlo statistics, (d) the histogram of the per-run minimum separation.
    """
    result = study.plan
    scenario, frame = result.scenario, result.frame
    r, T = scenario.safety_distance, scenario.horizon
    ol, cl = study.open_loop, study.closed_loop
    t = cl.t
    axis = _AXIS.get(result.maneuver, 1)
    stats = study.stats
    fig = _new_figure(path is None, figsize=(13.0 if stats is not None else 10.0, 9.0))
    if stats is not None:
        gs = fig.add_gridspec(3, 2, width_ratios=(2.2, 1.0), hspace=0.42, wspace=0.22,
                              left=0.07, right=0.98, bottom=0.07, top=0.9)
        ax_d = fig.add_subplot(gs[:, 1])
    else:
        gs = fig.add_gridspec(3, 1, hspace=0.42, left=0.09, right=0.97, bottom=0.07, top=0.9)
    ax_a = fig.add_subplot(gs[0, 0])
    ax_b = fig.add_subplot(gs[1, 0], sharex=ax_a)
    ax_c = fig.add_subplot(gs[2, 0], sharex=ax_a)

    def channel(p: np.ndarray) -> np.ndarray:
        return (p - frame.route(t)) @ frame.axes[axis]

    # (a) deviation in the maneuver channel
    ax_a.axhline(0.0, color=_ROUTE, ls="--", lw=1.1, label="planned route")
    ax_a.plot(t, channel(cl.reference_positions), color=_OPTIMAL, lw=2.4, label="optimal (plan)")
    ax_a.plot(t, channel(ol.positions), color=_OPEN, lw=1.3, label="open loop")
    ax_a.plot(t, channel(cl.positions), color=_CLOSED, lw=1.3, ls=(0, (5, 2)),
              label="closed loop (LQR)")
    dev = channel(cl.reference_positions)
    lo, hi = min(float(dev.min()), 0.0), max(float(dev.max()), 0.0)
    pad = 0.25 * max(hi - lo, 1e-3)
    ax_a.set_ylim(lo - pad, hi + pad)  # the open loop may leave the frame: (b) shows how far
    ax_a.set_ylabel(_CHANNEL_LABEL[axis])
    ax_a.set_title(f"(a) {result.maneuver} deviation from the planned route", loc="left",
                   fontsize=10.5)
    ax_a.grid(True, alpha=0.3)
    ax_a.legend(loc="best", fontsize=8, framealpha=0.9)

    # (b) tracking error
    floor = 1e-6 * r
    ax_b.semilogy(t, np.maximum(ol.deviation, floor), color=_OPEN, lw=1.3,
                  label=f"open loop (max {ol.max_deviation:.3g} m)")
    ax_b.semilogy(t, np.maximum(cl.deviation, floor), color=_CLOSED, lw=1.3,
                  label=f"closed loop (max {cl.max_deviation:.3g} m)")
    ax_b.axhline(1e-3 * r, color="k", ls=":", lw=1.0, label=f"1e-3 r = {1e-3 * r:g} m")
    ax_b.set_ylabel("distance from the plan (m)")
    ax_b.set_title("(b) distance from the planned optimal position", loc="left", fontsize=10.5)
    ax_b.grid(True, which="both", alpha=0.3)
    ax_b.legend(loc="best", fontsize=8, framealpha=0.9)

    # (c) separation
    for i, intr in enumerate(scenario.intruders):
        q = intr.at(t)
        c = _intruder_color(i)
        lab = f"intruder {i + 1}" if len(scenario.intruders) > 1 else "intruder"
        ax_c.plot(t, np.linalg.norm(cl.reference_positions - q, axis=1), color=_OPTIMAL, lw=2.4,
                  label="optimal" if i == 0 else None)
        ax_c.plot(t, np.linalg.norm(ol.positions - q, axis=1), color=_OPEN, lw=1.2,
                  label="open loop" if i == 0 else None)
        ax_c.plot(t, np.linalg.norm(cl.positions - q, axis=1), color=_CLOSED, lw=1.2,
                  ls=(0, (5, 2)), label="closed loop" if i == 0 else None)
        if len(scenario.intruders) > 1:
            j = int(np.argmin(np.linalg.norm(cl.positions - q, axis=1)))
            ax_c.annotate(lab, (t[j], float(np.linalg.norm(cl.positions[j] - q[j]))),
                          xytext=(4, -12), textcoords="offset points", fontsize=8, color=c)
    ax_c.axhline(r, color="k", ls=":", lw=1.2, label=f"r = {r:g} m")
    if math.isfinite(cl.min_separation):
        ax_c.plot([cl.min_separation_time], [cl.min_separation], "o", mfc="white", mec=_CLOSED,
                  mew=1.8, ms=7, zorder=5)
        ax_c.annotate(f"closed loop min {cl.min_separation:.3f} m\nat t = "
                      f"{cl.min_separation_time:.1f} s", (cl.min_separation_time, cl.min_separation),
                      xytext=(12, 28), textcoords="offset points", fontsize=8.5,
                      arrowprops={"arrowstyle": "->", "color": "0.3"},
                      bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.6"})
        ax_c.set_ylim(0.0, max(3.0 * r, 1.05 * cl.min_separation + r))
    else:
        ax_c.text(0.5, 0.5, "no intruders", transform=ax_c.transAxes, ha="center", color="0.35")
    ax_c.set_xlim(0.0, T)
    ax_c.set_xlabel("time t (s)")
    ax_c.set_ylabel("separation (m)")
    ax_c.set_title("(c) separation from the intruders (continuous time)", loc="left",
                   fontsize=10.5)
    ax_c.grid(True, alpha=0.3)
    ax_c.legend(loc="upper right", fontsize=8, framealpha=0.9)
    for ax in (ax_a, ax_b):
        ax.tick_params(labelbottom=False)

    if stats is not None:
        ms = stats.min_separation
        ax_d.hist(ms, bins=max(10, min(40, stats.runs // 3)), color=_CLOSED, alpha=0.75,
                  orientation="horizontal")
        ax_d.axhline(r, color="k", ls=":", lw=1.2, label=f"r = {r:g} m")
        ax_d.axhline(stats.min_separation_p5, color="C1", lw=1.2,
                     label=f"p5 = {stats.min_separation_p5:.3f} m")
        ax_d.axhline(stats.min_separation_median, color="C0", lw=1.2,
                     label=f"median = {stats.min_separation_median:.3f} m")
        ax_d.set_xlabel("runs")
        ax_d.set_ylabel("minimum separation (m)")
        ax_d.set_title(f"(d) {stats.runs} runs: loss of separation "
                       f"{100 * stats.loss_of_separation_fraction:.1f} %", loc="left",
                       fontsize=10.5)
        ax_d.grid(True, alpha=0.3)
        ax_d.legend(loc="best", fontsize=8, framealpha=0.9)

    s = study.settings
    if title is None:
        title = (f"{scenario.name or 'scenario'}: {s['plant']} plant, open vs closed loop "
                 f"({s['gain']}-horizon LQR)")
    lim = scenario.attitude_limit
    sub = [f"r = {r:g} m", f"T = {T:g} s", f"{s['integrator']} dt = {s['dt']:g} s",
           "attitude unbounded" if lim is None else f"attitude limit {lim:g} rad",
           f"closed-loop min separation {cl.min_separation:.4f} m"]
    fig.suptitle(title, fontsize=13, y=0.985)
    fig.text(0.5, 0.945, ", ".join(sub), ha="center", va="center", fontsize=9.5, color="0.3")
    if path is not None:
        save_figure(fig, path)
    return fig


# ---------------------------------------------------------------------------------- encounters
def plot_relative(report: list[dict], path: str | os.PathLike[str] | None = None, *,
                  title: str | None = None, names: list[str] | None = None) -> Figure:
    """The paper's Fig. 3 for each intruder: the normalized relative frame and collision cone.

    Intruder at the origin, standing still, with its protected circle of radius ``r_n``; the own
    UAV on the +x axis at ``D_n``, moving with the unit relative velocity at angle ``alpha`` to
    the line of sight (the paper's sign: + into the upper half-plane); the cone
    ``|alpha| < arcsin(r_n / D_n)`` of eq. (17) shaded. Lengths are normalized (s).

    Parameters
    ----------
    report : list of dict
        :func:`cvxavoid.encounter.report.encounter_report` (uses ``D_n``, ``r_n``, ``alpha``,
        ``alpha_limit``, ``conflict``, ``relative_speed``); one panel per intruder.
    path : str or os.PathLike, optional
        Save the figure there (atomically, as :func:`plot_plan`).
    title : str, optional
        Figure title.
    names : list of str, optional
        Panel titles (default ``intruder 0``, ...).

    Returns
    -------
    matplotlib.figure.Figure
    """
    n = max(len(report), 1)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = _new_figure(path is None, figsize=(5.0 * cols, 3.6 * rows + 0.7))
    for k in range(n):
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        if not report:
            ax.set_title("no intruders")
            continue
        e = report[k]
        label = names[k] if names else f"intruder {k}"
        if e["D_n"] is None or e["alpha"] is None:
            ax.set_title(f"{label}: no relative motion")
            continue
        d_n, r_n = float(e["D_n"]), float(e["r_n"])
        a, lim = math.radians(e["alpha"]), math.radians(e["alpha_limit"])
        ax.add_patch(_circle(r_n))
        ax.plot([0], [0], "o", color="C3", label="intruder (origin, at rest)")
        ax.plot([d_n], [0], "o", color="C2", label="own UAV")
        # the cone: lines from the own UAV tangent to the circle, at +-limit from the los
        far = 1.25 * d_n
        for sgn in (1, -1):
            ax.plot([d_n, d_n - far * math.cos(lim)], [0, sgn * far * math.sin(lim)], "--",
                    color="0.4", lw=1)
        tri_x = [d_n, d_n - far * math.cos(lim), d_n - far * math.cos(lim)]
        tri_y = [0, far * math.sin(lim), -far * math.sin(lim)]
        ax.fill(tri_x, tri_y, color="C1", alpha=0.12, lw=0, label="eq. (17) cone")
        # relative path: direction (-cos a, sin a), drawn to the closest approach and beyond
        length = max(2.0 * d_n * max(math.cos(a), 0.0), 0.6 * d_n)
        ax.plot([d_n, d_n - length * math.cos(a)], [0, length * math.sin(a)], color="C0", lw=1.2,
                label="relative path")
        arrow = 0.25 * d_n
        ax.annotate("", xy=(d_n - arrow * math.cos(a), arrow * math.sin(a)), xytext=(d_n, 0),
                    arrowprops={"arrowstyle": "->", "color": "C0", "lw": 2})
        ax.plot([0, d_n], [0, 0], color="0.6", lw=0.8)
        verdict = "conflict" if e["conflict"] else "no conflict"
        ax.set_title(f"{label}: D_n = {d_n:.3g} s, r_n = {r_n:.3g} s\n"
                     f"\u03b1 = {e['alpha']:.2f}\u00b0, limit {e['alpha_limit']:.2f}\u00b0: {verdict}",
                     fontsize=9.5)
        span = 1.1 * max(d_n, r_n)
        ax.set_xlim(-span, 1.15 * d_n + 0.1 * span)
        ax.set_ylim(-0.6 * span, 0.6 * span)
        ax.set_xlabel("x / |v_r| (s)")
        ax.set_ylabel("y / |v_r| (s)")
        if k == 0:
            ax.legend(loc="lower left", fontsize=7.5, framealpha=0.9)
    fig.suptitle(title or "Encounters in normalized relative coordinates (paper Fig. 3)", fontsize=12)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def _circle(radius: float):
    from matplotlib.patches import Circle

    return Circle((0.0, 0.0), radius, facecolor="C3", alpha=0.15, edgecolor="C3", label="r_n")


# ---------------------------------------------------------------------------------- fleets
def _fleet_samples(result, samples: int = 1201):
    """Fleet times and every UAV's final positions there (nan where not in the air)."""
    from cvxavoid.fleet.plan import trajectory_function

    uavs = result.fleet.uavs
    t = np.linspace(min(u.departure for u in uavs), max(u.arrival for u in uavs), samples)
    pos = np.array([trajectory_function(u, p)(t) for u, p in zip(uavs, result.uavs, strict=True)])
    pos[~np.isfinite(pos)] = np.nan
    return t, pos


def plot_fleet(result, path: str | os.PathLike[str] | None = None, *, max_pairs: int = 12,
               pyplot: bool = False) -> Figure:
    """The paper's Figs. 13, 15 and 16 for a :class:`~cvxavoid.fleet.plan.FleetResult`.

    (a) plan view: straight routes dashed, final trajectories solid, maneuvering UAVs marked;
    (b) altitude vs time of every UAV; (c) the distance of each pair (the ``max_pairs`` closest
    ones) divided by its r, vs time, with the line 1 (= r).
    """
    t, pos = _fleet_samples(result)
    uavs = result.fleet.uavs
    fig = _new_figure(pyplot, figsize=(15, 4.6), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    for k, (u, p) in enumerate(zip(uavs, result.uavs, strict=True)):
        c = f"C{k % 10}"
        ax1.plot([u.start[0], u.end[0]], [u.start[1], u.end[1]], "--", color=c, lw=0.8, alpha=0.6)
        ax1.plot(pos[k, :, 0], pos[k, :, 1], "-", color=c, lw=1.4,
                 label=f"{u.name} ({p.status})" if len(uavs) <= 12 else None)
        ax1.plot(*u.start[:2], "o", color=c, ms=4)
        ax2.plot(t, pos[k, :, 2], color=c, lw=1.2 if p.maneuvered else 0.8)
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set(xlabel="x (m)", ylabel="y (m)", title="plan view (routes dashed)")
    if len(uavs) <= 12:
        ax1.legend(fontsize=7, loc="best")
    ax2.set(xlabel="t (s)", ylabel="z (m)", title="altitudes")
    R = result.fleet.radii()
    ratios = []
    for i in range(len(uavs)):
        for j in range(i + 1, len(uavs)):
            d = np.linalg.norm(pos[i] - pos[j], axis=1) / R[i, j]
            if np.isfinite(d).any():
                ratios.append((float(np.nanmin(d)), i, j, d))
    ratios.sort(key=lambda x: x[0])
    for m, i, j, d in ratios[:max_pairs]:
        ax3.plot(t, d, lw=1.0, label=f"{uavs[i].name}-{uavs[j].name} (min {m:.3f})")
    ax3.axhline(1.0, color="k", lw=1.0, ls=":", label="r")
    top = min(6.0, max([np.nanmax(d) for *_, d in ratios[:max_pairs]], default=2.0))
    ax3.set(xlabel="t (s)", ylabel="distance / r", title="pair distances (units of each pair's r)",
            ylim=(0.0, top))
    ax3.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{result.fleet.name or 'fleet'}: {len(uavs)} UAVs, "
                 f"{sum(p.maneuvered for p in result.uavs)} maneuvered, min separation "
                 f"{result.min_separation:.4f} r, {'verified' if result.verified else 'NOT verified'}")
    if path is not None:
        save_figure(fig, path)
    return fig


def animate_fleet(result, path: str | os.PathLike[str], *, frames: int = 120, fps: int = 15) -> Path:
    """An animated GIF of the fleet in plan view (matplotlib ``FuncAnimation``, Pillow writer),
    each UAV with its safety circle of radius min r / 2 (two circles touch at r); written
    atomically."""
    import tempfile

    from matplotlib.animation import FuncAnimation, PillowWriter

    t, pos = _fleet_samples(result, frames)
    uavs = result.fleet.uavs
    R = result.fleet.radii()
    r_half = 0.5 * float(np.min(R[R > 0])) if len(uavs) > 1 else 1.0
    fig = _new_figure(False, figsize=(6, 6), layout="constrained")
    ax = fig.subplots()
    for k, u in enumerate(uavs):
        ax.plot([u.start[0], u.end[0]], [u.start[1], u.end[1]], "--", color=f"C{k % 10}", lw=0.6, alpha=0.5)
    dots = ax.scatter(pos[:, 0, 0], pos[:, 0, 1], s=12, c=[f"C{k % 10}" for k in range(len(uavs))])
    circles = [ax.add_patch(_mpl_circle((0, 0), r_half, f"C{k % 10}")) for k in range(len(uavs))]
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x (m)", ylabel="y (m)")
    title = ax.set_title("")

    def update(n):
        xy = pos[:, n, :2]
        dots.set_offsets(np.nan_to_num(xy, nan=1e12))
        for c, p in zip(circles, xy, strict=True):
            c.set_visible(bool(np.all(np.isfinite(p))))
            if c.get_visible():
                c.center = tuple(p)
        title.set_text(f"t = {t[n]:.1f} s")
        return [dots, title, *circles]

    anim = FuncAnimation(fig, update, frames=len(t), blit=False)
    path = Path(path)
    with tempfile.TemporaryDirectory(dir=path.parent if str(path.parent) else ".") as tmp:
        out = Path(tmp) / "anim.gif"
        anim.save(out, writer=PillowWriter(fps=fps))
        data = out.read_bytes()
    return atomic_write(path, lambda fh: fh.write(data), binary=True)


def _mpl_circle(center, radius: float, color: str):
    from matplotlib.patches import Circle

    return Circle(center, radius, fill=False, color=color, lw=0.8)
