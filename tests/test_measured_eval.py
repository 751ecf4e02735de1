"""`pothole eval --drives` with the measured extras: per-size and per-pothole rows, the commit, the plots; one
short real drive through the whole system (2 potholes, fusion only)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from harness import make_config

from tools.sim import plots
from tools.sim.evaluate import score_rank_agreement, spearman

ROOT = Path(__file__).resolve().parents[1]
CONTRACT = {"speeds_mph", "drives_per_speed", "rendered", "pipelines", "drives"}


@pytest.mark.slow
def test_one_drive_eval_with_rows_sizes_and_plots(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    cfgpath = make_config(tmp_path)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "eval",
            "--drives",
            "1",
            "--speeds",
            "30",
            "--potholes",
            "2",
            "--pipeline",
            "fusion",
            "--json",
            "--work",
            str(tmp_path / "work"),
            "--config",
            str(cfgpath),
            "--plots",
            str(tmp_path / "plots"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout)
    assert set(res) >= CONTRACT | {"by_speed", "by_size", "potholes", "commit"}
    fig = res["pipelines"]["fusion"]
    assert fig is not None and fig["truth"] == 2
    # the same run's fusion finals placed by the true pose: on the potholes, without the GNSS bias
    placed = res["placed_by_truth"]["fusion"]
    assert placed["truth"] == 2 and placed["matched"] >= 1 and placed["position_err_m_mean"] < 0.3, placed
    assert res["detector"] is False
    goal = [r for r in res["potholes"] if r["diameter_m"] >= 0.3 and r["depth_true_m"] >= 0.025]
    assert res["by_goal_class"]["fusion"]["goal class"]["truth"] == len(goal)
    rows = res["potholes"]
    assert len(rows) == 2 and {r["pipeline"] for r in rows} == {"fusion"} and {r["speed_mph"] for r in rows} == {30}
    assert sum(r["matched"] for r in rows) == fig["matched"]
    for r in rows:
        if r["matched"] and r["depth_found_m"] is not None:
            assert r["depth_err_mm"] == pytest.approx((r["depth_found_m"] - r["depth_true_m"]) * 1000)
    sizes = res["by_size"]["fusion"]
    assert sum(c["truth"] for c in sizes.values()) == 2
    assert sum(c["matched"] for c in sizes.values()) == fig["matched"]
    assert res["by_speed"]["30"]["fusion"]["truth"] == 2
    assert "score_depth_spearman" in fig and "score_depth_spearman" in res["by_speed"]["30"]["fusion"]
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(plots.FILES)


def test_spearman_ranks_with_ties_and_refuses_too_little() -> None:
    assert spearman([1, 2, 3, 4], [10, 20, 30, 45]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 1, 2, 3], [1, 2, 3, 4]) == pytest.approx(0.9486833, abs=1e-6)  # scipy.stats.spearmanr
    assert spearman([1, 2], [1, 2]) is None and spearman([1, 1, 1], [1, 2, 3]) is None


def test_score_rank_agreement_uses_matched_scored_rows_only() -> None:
    rows = [
        {"matched": True, "score_found": 0.2, "depth_true_m": 0.02},
        {"matched": True, "score_found": 0.5, "depth_true_m": 0.05},
        {"matched": True, "score_found": 0.9, "depth_true_m": 0.08},
        {"matched": True, "score_found": None, "depth_true_m": 0.01},
        {"matched": False, "score_found": 0.1, "depth_true_m": 0.09},
    ]
    got = score_rank_agreement(rows)
    assert got["scored"] == 3 and got["score_depth_spearman"] == pytest.approx(1.0)
    assert got["score_depth_spearman_ci"] is None  # too few pairs for an interval
    rows[2]["score_found"] = 0.1
    assert score_rank_agreement(rows)["score_depth_spearman"] == pytest.approx(-0.5)


def test_spearman_interval_brackets_the_estimate_and_narrows_with_pairs() -> None:
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.01, 0.12, 200)
    score = depth + rng.normal(0, 0.03, 200)
    rows = [
        {"matched": True, "score_found": float(s), "depth_true_m": float(d)} for s, d in zip(score, depth, strict=True)
    ]
    big = score_rank_agreement(rows)
    small = score_rank_agreement(rows[:20])
    lo, hi = big["score_depth_spearman_ci"]
    assert lo < big["score_depth_spearman"] < hi and lo > 0.5
    slo, shi = small["score_depth_spearman_ci"]
    assert (shi - slo) > (hi - lo)
