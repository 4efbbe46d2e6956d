"""DAIDALUS traffic files and metrics against DAIDALUS's own output (external oracle).

The oracle lives outside the repository, read in place: ``../shared/external/daidalus`` beside
the repository (override with ``CVXAVOID_DAIDALUS_DIR``). Its README gives the provenance
(github.com/nasa/daidalus v2.0.4, NOSA 1.3); nothing of it is copied here. Gold values: the
433 rows of ``cases.json`` with DAIDALUS output (``H1.daa`` and ``H1_SUM.daa``), each compared
within its own print rounding ``gold_tolerance_abs``.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

from cvxavoid.encounter.daa import daa_metrics, relative_state, tcpa
from cvxavoid.exceptions import ScenarioError
from cvxavoid.scenario import load_scenario
from cvxavoid.traffic import NMI, read_traffic, traffic_states

DAIDALUS = Path(os.environ.get("CVXAVOID_DAIDALUS_DIR")
                or Path(__file__).resolve().parents[2] / "shared" / "external" / "daidalus")

#: cases.json gold key -> DAAMetrics field
GOLD = {
    "horizontal_separation_m": "horizontal_separation",
    "vertical_separation_m": "vertical_separation",
    "horizontal_closure_rate_mps": "horizontal_closure_rate",
    "vertical_closure_rate_mps": "vertical_closure_rate",
    "tcpa_s": "tcpa", "dcpa_m": "dcpa", "hmd_m": "hmd", "vmd_m": "vmd",
    "tcoa_s": "tcoa", "taumod_s": "taumod",
}  # fmt: skip


@pytest.fixture(scope="module")
def cases():
    path = DAIDALUS / "cases.json"
    if not path.is_file():
        pytest.fail(f"DAIDALUS oracle not found at {DAIDALUS} (set CVXAVOID_DAIDALUS_DIR)")
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def gold_cases(cases):
    gold = [c for c in cases if c["gold"]]
    assert len(gold) == 433
    assert {c["source"]["scenario"] for c in gold} == {"Scenarios/H1.daa", "Scenarios/H1_SUM.daa"}
    return gold


def _params(cases) -> tuple[float, float]:
    (lookahead,) = {c["params"]["lookahead_s"] for c in cases}
    (dmod,) = {c["params"]["dmod_m"] for c in cases}
    return lookahead, dmod


def _check_gold(gold_cases, metrics) -> None:
    for key, name in GOLD.items():
        gold = np.array([np.nan if c["gold"][key] is None else c["gold"][key] for c in gold_cases])
        tol = np.array([c["gold_tolerance_abs"][key] for c in gold_cases])
        ours = metrics[name]
        np.testing.assert_array_equal(np.isnan(ours), np.isnan(gold), err_msg=f"{name}: blanks")
        ok = ~np.isnan(gold)
        err = np.abs(ours[ok] - gold[ok])
        worst = int(np.argmax(err / tol[ok])) if ok.any() else 0
        assert np.all(err <= tol[ok]), (name, err[worst], tol[ok][worst])


def test_metrics_match_daidalus_gold_from_enu_states(gold_cases):
    s, v = relative_state([c["own"]["position_m"] for c in gold_cases],
                          [c["own"]["velocity_mps"] for c in gold_cases],
                          [c["intruder"]["position_m"] for c in gold_cases],
                          [c["intruder"]["velocity_mps"] for c in gold_cases])
    lookahead, dmod = _params(gold_cases)
    _check_gold(gold_cases, daa_metrics(s, v, lookahead, dmod).as_dict())


def _from_files(selected):
    """Own and intruder states of each case, read from the traffic file itself."""
    files, rows = {}, []
    for c in selected:
        src = c["source"]
        if src["scenario"] not in files:
            files[src["scenario"]] = read_traffic(DAIDALUS / src["scenario"])
        tf = files[src["scenario"]]
        st = tf.states(src["time_s"])
        assert st.names[0] == src["ownship"]
        i = st.names.index(src["intruder"])
        rows.append((st.positions[0], st.velocities[0], st.positions[i], st.velocities[i]))
    return [np.array(x) for x in zip(*rows, strict=True)]


def test_metrics_match_daidalus_gold_from_daa_files(gold_cases):
    po, vo, pi, vi = _from_files(gold_cases)
    lookahead, dmod = _params(gold_cases)
    _check_gold(gold_cases, daa_metrics(*relative_state(po, vo, pi, vi), lookahead, dmod).as_dict())


def test_projection_reproduces_the_enu_states(cases):
    po, vo, pi, vi = _from_files(cases)
    for ours, key, sub in ((po, "own", "position_m"), (vo, "own", "velocity_mps"),
                           (pi, "intruder", "position_m"), (vi, "intruder", "velocity_mps")):
        ref = np.array([c[key][sub] for c in cases])
        # cases.json prints 1e-9: anything beyond a few ulps of that is a different projection
        assert np.max(np.abs(ours - ref)) < 1e-8, (key, sub)


def test_velocity_projection_matters(gold_cases):
    """Using the file's velocities unprojected moves DCPA by metres (README: up to 2.1 m)."""
    s, v = relative_state([c["own"]["position_m"] for c in gold_cases],
                          [c["own"]["velocity_unprojected_mps"] for c in gold_cases],
                          [c["intruder"]["position_m"] for c in gold_cases],
                          [c["intruder"]["velocity_unprojected_mps"] for c in gold_cases])
    m = daa_metrics(s, v).dcpa
    gold = np.array([c["gold"]["dcpa_m"] for c in gold_cases])
    assert np.max(np.abs(m - gold)) > 1.0


def test_h0_xyz_seed_closest_approach(cases):
    """H0: head-on, closest approach 0.5 nmi at t = 100 s (the seed H0.txt), every state."""
    h0 = [c for c in cases if c["source"]["scenario"] == "Scenarios/H0_0_120.xyz"]
    assert len(h0) == 121
    po, vo, pi, vi = _from_files(h0)
    s, v = relative_state(po, vo, pi, vi)
    t = np.array([c["source"]["time_s"] for c in h0])
    t_cpa = tcpa(s, v, clamp=False)
    line_dcpa = np.linalg.norm(s[:, :2] + t_cpa[:, None] * v[:, :2], axis=1)
    np.testing.assert_allclose(t + t_cpa, 100.0, rtol=0, atol=1e-3)
    np.testing.assert_allclose(line_dcpa, 0.5 * NMI, rtol=0, atol=1e-3)
    first = t == 0
    assert tcpa(s[first], v[first]) == pytest.approx(100.0, abs=1e-3)
    assert daa_metrics(s[first], v[first]).dcpa == pytest.approx(0.5 * NMI, abs=1e-3)


def test_geodetic_track_groundspeed_files():
    """The trk/gs/vs .daa files: H0 as above; C1 (crossing) against the seed C1.txt by hand.

    C1's seed puts the intruder 0.5 nmi north of the ownship at t = 100 s, flying west at 180 kt
    while the ownship flies north at 120 kt: s = (0, -0.5) nmi, v = (180, 120) kt, so
    tcpa = 60 / 46800 h = 4.615 s and dcpa = 0.5 * 180 / sqrt(46800) nmi = 770.5 m.
    The files print lat/lon to 1e-6 deg (0.11 m), hence the tolerances.
    """
    st = traffic_states(DAIDALUS / "Scenarios/H0_0_120.daa", 0.0)
    s, v = relative_state(st.positions[0], st.velocities[0], st.positions[1], st.velocities[1])
    assert float(tcpa(s, v)) == pytest.approx(100.0, abs=1e-3)
    assert float(daa_metrics(s, v, lookahead=200).dcpa) == pytest.approx(0.5 * NMI, abs=0.2)
    st = traffic_states(DAIDALUS / "Scenarios/C1_0_120.daa", 100.0)
    s, v = relative_state(st.positions[0], st.velocities[0], st.positions[1], st.velocities[1])
    m = daa_metrics(s, v)
    assert float(m.horizontal_separation) == pytest.approx(0.5 * NMI, abs=0.2)
    assert float(m.tcpa) == pytest.approx(60 / 46800 * 3600, abs=1e-3)
    assert float(m.dcpa) == pytest.approx(0.5 * 180 / math.sqrt(46800) * NMI, abs=0.2)


# ---------------------------------------------------------------------------------- bad files
HEADER = "NAME lat lon alt vx vy vz time\n"
UNITS = "[none] [deg] [deg] [ft] [knot] [knot] [fpm] [s]\n"
ROW0 = "Own, 33.8, -117.0, 17000, 0, 200, 0, 0\nIntr, 34.5, -117.0, 17000, 0, -600, 0, 0\n"
ROW1 = "Own, 33.81, -117.0, 17000, 0, 200, 0, 1\n"

BAD_FILES = [
    (HEADER + ROW0, None, r"line 2: missing units line"),
    (HEADER + UNITS.replace("[knot] [knot]", "[knot] [furlong]") + ROW0, None,
     r"line 2: unknown unit '\[furlong\]' of column 'vy'"),
    (HEADER + UNITS.replace("[ft]", "[deg]") + ROW0, None,
     r"line 2: unit '\[deg\]' of column 'alt' is not a unit of length"),
    (HEADER + UNITS + "Own, 33.8, -117.0, 17000, 0, 200, 0\n", None, r"line 3: expected 8 fields .*got 7"),
    (HEADER + UNITS + ROW0 + "Own, 33.8, -117.0, x, 0, 200, 0, 1\n", None,
     r"line 5: column 'alt': expected a finite number, got 'x'"),
    (HEADER + UNITS + ROW0 + "Intr, 34.5, -117.0, 17000, 0, -600, 0, 1\n", 1.0,
     r"ownship 'Own' \(the first aircraft, line 3\) has no row at time 1 s \(line 5\)"),
    (HEADER + UNITS + ROW0 + ROW1, 5.0,
     r"time 5 s is outside the file \(time steps 0 \.\. 1 s on lines 3-5\)"),
    (HEADER + UNITS + ROW0 + ROW1, 0.5, r"time 0.5 s is not a time step of the file"),
    (HEADER + UNITS + ROW0 + "Own, 33.8, -117.0, 17000, 0, 200, 0, 0\n", None,
     r"line 5: aircraft 'Own' appears twice at time 0 s \(also line 3\)"),
    ("NAME lat lon alt time\n[none] [deg] [deg] [ft] [s]\n", None, r"no velocity columns"),
    (HEADER + UNITS, None, r"no data rows"),
]


@pytest.mark.parametrize(("text", "time", "match"), BAD_FILES)
def test_bad_traffic_files(tmp_path, text, time, match):
    path = tmp_path / "bad.daa"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=match) as info:
        traffic_states(path, time)
    assert info.value.field == "<file>" and str(path) in info.value.reason


def test_comments_and_parameter_lines_are_skipped(tmp_path):
    path = tmp_path / "ok.daa"
    path.write_text("# a comment\nlookahead_time = 180 [s]\n\n" + HEADER + UNITS + ROW0 + ROW1)
    f = read_traffic(path)
    assert f.aircraft == ("Own", "Intr") and f.times.tolist() == [0.0, 1.0]
    assert [r.line for r in f.rows] == [6, 7, 8]
    st = f.states(1.0)
    assert st.names == ("Own",) and st.lines == (8,)


@pytest.mark.parametrize(("text", "time", "match"), BAD_FILES)
def test_bad_traffic_files_exit_2(tmp_path, capsys, text, time, match):
    path = tmp_path / "bad.daa"
    path.write_text(text)
    code, out, err = run_cli(capsys, "encounter", str(path), *(["--time", str(time)] if time else []))
    assert code == 2 and out == ""
    assert err.startswith(f"cvxavoid: error: {path}") and err.count("\n") == 1
    assert re.search(match, err)


def test_bad_traffic_file_message(tmp_path, capsys):
    path = tmp_path / "bad.daa"
    path.write_text(HEADER + UNITS + "Own, 33.8, -117.0, 17000, 0, 200, 0\n")
    code, out, err = run_cli(capsys, "encounter", str(path))
    assert code == 2 and out == ""
    fields = "NAME, lat, lon, alt, vx, vy, vz, time"
    assert err == f"cvxavoid: error: {path} line 3: expected 8 fields ({fields}), got 7\n"


def test_bad_traffic_file_in_a_scenario_names_the_key(tmp_path):
    (tmp_path / "bad.daa").write_text(HEADER + ROW0)
    (tmp_path / "s.yaml").write_text("traffic: {file: bad.daa}\nsafety_distance: 500\nhorizon: 60\n")
    with pytest.raises(ScenarioError, match=r"bad\.daa line 2: missing units line") as info:
        load_scenario(tmp_path / "s.yaml")
    assert info.value.field == "traffic.file"
