"""Tests of the figures (cvxavoid.plotting)."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from helpers import cached_plan  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from cvxavoid.api import plan  # noqa: E402
from cvxavoid.plotting import plot_plan, save_figure  # noqa: E402
from cvxavoid.scenario import Scenario  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NAMES = ("simulation1", "blocked_end", "no_conflict", "vertical_crossing", "two_intruders")


@pytest.fixture(scope="module")
def results():
    return {name: cached_plan(name) for name in NAMES}  # shared with the other test files


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _texts(fig: Figure) -> list[str]:
    return [t.get_text() for t in fig.findobj(matplotlib.text.Text)]


@pytest.mark.parametrize("name", NAMES)
def test_three_panels(results, name):
    fig = plot_plan(results[name])
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 3
    titles = [ax.get_title(loc="left") for ax in fig.axes]
    assert [t[:3] for t in titles] == ["(a)", "(b)", "(c)"]
    assert fig.axes[2].get_xlabel() == "time t (s)"
    assert fig.axes[2].get_ylabel() == "separation (m)"


def test_lateral_plan_view(results):
    fig = plot_plan(results["simulation1"])
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "y (m)")
    assert ax.get_aspect() == 1.0
    assert "lateral deviation" in fig.axes[1].get_ylabel()


def test_vertical_side_view(results):
    fig = plot_plan(results["vertical_crossing"])
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("along-track distance (m)", "altitude z (m)")
    assert "side view" in ax.get_title(loc="left")
    assert "vertical deviation" in fig.axes[1].get_ylabel()


def test_title_and_annotations(results):
    res = results["simulation1"]
    fig = plot_plan(res)
    title = fig._suptitle.get_text()
    assert title.startswith("simulation1: optimal") and "right" in title
    assert f"{res.cost:.6g}" in title
    texts = _texts(fig)
    expected = f"min {res.min_separation:.4f} m at t = {res.min_separation_time:.1f} s"
    assert expected in texts
    assert any(re.fullmatch(r"min \d+\.\d{4} m at t = \d+\.\d s", t) for t in texts)
    # every separation printed has the subtitle's precision (24.9999 m is not "25.000 m")
    subtitle = next(t for t in texts if t.startswith("r = ") and "T = " in t)
    assert f"min separation of the plan {res.min_separation:.4f} m" in subtitle
    callout = f"{res.min_separation:.4f} m\nt = {res.min_separation_time:.1f} s"
    assert callout in _texts(fig.axes[0].figure) and not any("25.000 m" in t for t in texts)
    # the safety distance is drawn in panel (c)
    r = res.scenario.safety_distance
    assert any(np.allclose(line.get_ydata(), r) for line in fig.axes[2].get_lines())


@pytest.mark.parametrize("name", ["simulation1", "two_intruders", "vertical_crossing"])
def test_deviation_panel_shows_the_whole_keep_out(results, name):
    from matplotlib.collections import PolyCollection

    ax = plot_plan(results[name]).axes[1]
    lo, hi = ax.get_ylim()
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)
             and c.get_label().startswith("keep-out")]
    assert bands
    for band in bands:
        y = np.concatenate([path.vertices[:, 1] for path in band.get_paths()])
        assert lo < y.min() and y.max() < hi


def _callout_boxes(fig):
    """Window extents of panel (a)'s closest-approach callouts (the texts ending in 's')."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    return [t.get_bbox_patch().get_window_extent(renderer) for t in ax.texts
            if re.search(r" m\nt = [\d.]+ s", t.get_text())], ax.get_window_extent(renderer)


def test_plan_view_callouts_do_not_overlap_and_stay_inside(results):
    for name in ("two_intruders", "vertical_crossing", "simulation1"):
        boxes, panel = _callout_boxes(plot_plan(results[name]))
        assert len(boxes) == len(results[name].scenario.intruders)
        for i, a in enumerate(boxes):
            assert panel.x0 <= a.x0 and a.x1 <= panel.x1 and panel.y0 <= a.y0 and a.y1 <= panel.y1, name
            assert not any(a.overlaps(b) for b in boxes[i + 1:]), name


def test_plan_curve_is_the_deviation(results):
    res = results["simulation1"]
    fig = plot_plan(res)
    plan_line = next(ln for ln in fig.axes[1].get_lines() if ln.get_label() == "plan")
    t, d = plan_line.get_xdata(), plan_line.get_ydata()
    assert np.allclose(d, res.deviation_at(t)[:, 1])
    assert d.min() < -1.0  # passes on the right: a negative (rightward) lateral deviation


def test_infeasible(results):
    fig = plot_plan(results["blocked_end"])
    assert "INFEASIBLE" in fig._suptitle.get_text()
    labels = [ln.get_label() for ax in fig.axes for ln in ax.get_lines()]
    assert "planned route" in labels and "plan" not in labels


def test_no_conflict(results):
    fig = plot_plan(results["no_conflict"])
    assert "no conflict" in fig._suptitle.get_text()
    assert "no conflict: no maneuver" in _texts(fig)


def test_two_intruders_annotates_both(results):
    fig = plot_plan(results["two_intruders"])
    mins = [t for t in _texts(fig) if t.startswith("min ")]
    assert len(mins) == 2
    assert any("intruder 1" in t for t in mins) and any("intruder 2" in t for t in mins)


def test_no_intruders():
    s = Scenario.from_dict({"own": {"position": [0, 0, 0], "velocity": [5, 0, 0]},
                            "intruders": [], "safety_distance": 10, "horizon": 60}, name="empty")
    fig = plot_plan(plan(s))
    assert len(fig.axes) == 3 and "no intruders" in _texts(fig)


def test_custom_title(results):
    fig = plot_plan(results["simulation1"], title="Fig. 6")
    assert fig._suptitle.get_text() == "Fig. 6"


def test_save_png_atomically(results, tmp_path):
    path = tmp_path / "plan.png"
    path.write_bytes(b"old")
    before = plt.get_fignums()
    fig = plot_plan(results["simulation1"], path)
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert [p.name for p in tmp_path.iterdir()] == ["plan.png"]  # no temp file left
    assert plt.get_fignums() == before  # a saved figure is not registered with pyplot
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_save_format_from_suffix(results, tmp_path):
    fig = plot_plan(results["no_conflict"])
    assert save_figure(fig, tmp_path / "plan.svg").read_text(encoding="utf-8").lstrip() \
        .startswith("<?xml")
    assert save_figure(fig, tmp_path / "plan").read_bytes().startswith(PNG_MAGIC)


def test_save_failure_leaves_nothing(results, tmp_path):
    with pytest.raises(OSError):
        plot_plan(results["no_conflict"], tmp_path / "missing" / "plan.png")
    assert list(tmp_path.iterdir()) == []


def test_needs_scenario_and_frame(results):
    with pytest.raises(ValueError, match="scenario"):
        plot_plan(dataclasses.replace(results["simulation1"], scenario=None))


def test_import_does_not_pull_matplotlib():
    code = ("import sys, cvxavoid, cvxavoid.plotting, cvxavoid.cli; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
