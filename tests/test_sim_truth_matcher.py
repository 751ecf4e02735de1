"""Scenario, truth and the truth matcher (priority 1 of issue 6)."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.sim import matcher, truth
from tools.sim.geo import Anchor
from tools.sim.potholes import WALL_POWER
from tools.sim.scenario import ScenarioError, from_dict, load, random_scenario
from tools.sim.surface import Surface

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / "tools" / "sim" / "scenarios" / "default.toml"


@pytest.fixture(scope="module")
def default_truth() -> dict:
    return truth.build(Surface(load(DEFAULT)))


def perfect(tr: dict) -> list[dict]:
    return [
        {k: p[k] for k in ("lat", "lon", "depth_max_m", "area_m2", "volume_m3", "severity_fhwa", "outline")}
        for p in tr["potholes"]
    ]


def test_default_scenario_has_12_potholes_and_distractors(default_truth: dict) -> None:
    assert len(default_truth["potholes"]) == 12
    kinds = {d["kind"] for d in default_truth["distractors"]}
    assert {"manhole", "patch", "speed_hump", "drain", "joint", "crack", "rut", "shadow"} <= kinds
    assert any(p["water_filled"] for p in default_truth["potholes"])


def test_truth_volume_matches_the_bowl_integral(default_truth: dict) -> None:
    # depth * (1 - rho^P) over a star-shaped outline integrates to area * depth * P / (P + 2)
    for p in default_truth["potholes"]:
        expect = p["area_m2"] * p["depth_max_m"] * WALL_POWER / (WALL_POWER + 2)
        assert p["volume_m3"] == pytest.approx(expect, rel=0.01), p["id"]
        assert p["depth_mean_m"] == pytest.approx(p["volume_m3"] / p["area_m2"], rel=1e-3)
        assert 0.1 <= p["width_m"] <= p["length_m"] <= 1.8


def test_truth_severities_follow_edge_severity(default_truth: dict) -> None:
    by_id = {p["id"]: p for p in default_truth["potholes"]}
    assert by_id["p001"]["severity_fhwa"] == "moderate"  # 30 mm
    assert by_id["p009"]["severity_fhwa"] == "low"  # 15 mm
    assert by_id["p010"]["severity_fhwa"] == "high"  # 120 mm
    assert by_id["p010"]["severity_astm"] in ("M", "H")


def test_outline_centroid_is_inside_and_positions_are_near_the_anchor(default_truth: dict) -> None:
    a = Anchor(39.1361, -84.5186)
    for p in default_truth["potholes"]:
        e, n = a.to_enu(p["lat"], p["lon"])
        assert np.hypot(e, n) < 320
        ring = np.array([a.to_enu(la, lo) for la, lo in p["outline"]])
        assert matcher._inside(ring, float(e), float(n))


def test_random_scenario_is_deterministic_and_valid() -> None:
    a = random_scenario(20, 7, 40)
    b = random_scenario(20, 7, 40)
    assert a == b and len(a.potholes) == 20
    sizes = [p.length_m for p in a.potholes]
    assert min(sizes) >= 0.15 and max(sizes) <= 1.5
    assert all(0.010 <= p.depth_m <= 0.120 for p in a.potholes)
    assert random_scenario(20, 8, 40) != a


def test_bad_scenario_names_the_key() -> None:
    with pytest.raises(ScenarioError, match=r"road.*lenght_m"):
        from_dict({"road": {"lenght_m": 100}})
    with pytest.raises(ScenarioError, match="unknown kind"):
        from_dict({"distractors": [{"kind": "cow", "s_m": 5.0, "t_m": 0.0}]})
    with pytest.raises(ScenarioError, match="depth_m"):
        from_dict({"potholes": [{"s_m": 5, "t_m": 0, "length_m": 0.5, "width_m": 0.4, "depth_m": 0.9}]})


def test_perfect_list_scores_one(default_truth: dict) -> None:
    s = matcher.summarise([matcher.match(default_truth, perfect(default_truth))])
    assert s["recall"] == 1.0 and s["precision"] == 1.0
    assert s["severity_fhwa_agreement"] == 1.0
    assert s["duplicates"] == 0 and s["false_positives"] == 0
    assert s["depth_err_mm_mean"] == pytest.approx(0.0, abs=1e-9)
    assert s["position_err_m_mean"] == pytest.approx(0.0, abs=1e-6)
    assert s["iou_mean"] > 0.97


def test_duplicate_shift_and_distractor_each_show_in_their_figure(default_truth: dict) -> None:
    found = perfect(default_truth)
    dup = copy.deepcopy(found[1])
    dup["lat"] += 0.2 / 111_000  # 20 cm north: the same pothole reported twice
    dup.pop("outline")
    found.append(dup)
    s = matcher.summarise([matcher.match(default_truth, found)])
    assert s["duplicates"] == 1 and s["false_positives"] == 0 and s["recall"] == 1.0
    assert s["precision"] == pytest.approx(12 / 13)

    found = perfect(default_truth)
    shifted = found[5]
    shifted.pop("outline")
    shifted["lon"] += 0.6 / (111_000 * np.cos(np.radians(39.1361)))  # 0.6 m east
    s = matcher.summarise([matcher.match(default_truth, found)])
    assert s["recall"] == 1.0
    assert s["position_err_m_mean"] == pytest.approx(0.6 / 12, rel=0.02)

    found = perfect(default_truth)
    far = found.pop(0)
    far["lat"] += 5.0 / 111_000  # 5 m away: no longer that pothole
    man = next(d for d in default_truth["distractors"] if d["kind"] == "manhole")
    found += [
        far,
        {
            "lat": man["lat"],
            "lon": man["lon"],
            "depth_max_m": 0.01,
            "area_m2": 0.28,
            "volume_m3": 0.002,
            "severity_fhwa": "low",
        },
    ]
    s = matcher.summarise([matcher.match(default_truth, found)])
    assert s["matched"] == 11 and s["recall"] == pytest.approx(11 / 12)
    assert s["false_positives"] == 2
    assert s["false_positives_by_kind"] == {"manhole": 1}


def test_depth_and_severity_errors(default_truth: dict) -> None:
    found = perfect(default_truth)
    for f in found:
        f["depth_max_m"] += 0.004
        f["volume_m3"] *= 1.1
    found[0]["severity_fhwa"] = "high"
    s = matcher.summarise([matcher.match(default_truth, found)])
    assert s["depth_err_mm_mean"] == pytest.approx(4.0, abs=1e-6)
    assert s["volume_err_pct_mean"] == pytest.approx(10.0, rel=1e-6)
    assert s["severity_fhwa_agreement"] == pytest.approx(11 / 12)
    lo, hi = s["recall_ci"]
    assert lo < 1.0 and hi == 1.0


def test_wilson_interval() -> None:
    assert matcher.wilson(0, 0) is None
    lo, hi = matcher.wilson(95, 100)  # type: ignore[misc]
    assert lo == pytest.approx(0.888, abs=0.002) and hi == pytest.approx(0.978, abs=0.002)


def test_eval_command_truth_found(tmp_path: Path, default_truth: dict) -> None:
    tp = tmp_path / "truth.json"
    truth.write(default_truth, tp)
    fp = tmp_path / "found.json"
    fp.write_text(json.dumps(perfect(default_truth)[:6]))
    out = subprocess.run(
        [sys.executable, "-m", "edge", "eval", "--truth", str(tp), "--found", str(fp), "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["recall"] == 0.5 and res["precision"] == 1.0 and res["matched"] == 6
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"lat": "x", "lon": 1}]))
    out = subprocess.run(
        [sys.executable, "-m", "edge", "eval", "--truth", str(tp), "--found", str(bad)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 2 and "item 0" in out.stderr and "'lat'" in out.stderr


def test_shape_iou_leaves_out_the_placement_error_and_nothing_else(default_truth: dict) -> None:
    """Outlines shifted 0.3 m east (a GNSS offset): the placed IoU drops, the shape IoU stays ~1; outlines grown
    by 30 % about their centre: both drop (the outline itself is wrong)."""
    shifted = perfect(default_truth)
    grown = perfect(default_truth)
    dlon = 0.3 / (111_320.0 * math.cos(math.radians(default_truth["potholes"][0]["lat"])))
    for f, g in zip(shifted, grown, strict=True):
        f["lon"] += dlon
        f["outline"] = [[la, lo + dlon] for la, lo in f["outline"]]
        c_la = sum(p[0] for p in g["outline"]) / len(g["outline"])
        c_lo = sum(p[1] for p in g["outline"]) / len(g["outline"])
        g["outline"] = [[c_la + 1.3 * (la - c_la), c_lo + 1.3 * (lo - c_lo)] for la, lo in g["outline"]]
    s = matcher.summarise([matcher.match(default_truth, shifted)])
    assert s["matched"] >= 10
    assert s["shape_iou_mean"] > 0.97 and s["iou_mean"] < 0.6
    g = matcher.summarise([matcher.match(default_truth, grown)])
    assert g["matched"] == len(grown)
    assert g["shape_iou_mean"] == pytest.approx(1 / 1.69, abs=0.03) and g["iou_mean"] == pytest.approx(
        1 / 1.69, abs=0.03
    )
