"""`pothole eval --drives` with the measured extras: per-size and per-pothole rows, the commit, the plots; one
short real drive through the whole system (2 potholes, fusion only)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from harness import make_config

from tools.sim import plots

ROOT = Path(__file__).resolve().parents[1]
CONTRACT = {"speeds_mph", "drives_per_speed", "rendered", "pipelines", "drives"}


@pytest.mark.slow
def test_one_drive_eval_with_rows_sizes_and_plots(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    cfgpath = make_config(tmp_path)
    out = subprocess.run([sys.executable, "-m", "edge", "eval", "--drives", "1", "--speeds", "30", "--potholes", "2",
                          "--pipeline", "fusion", "--json", "--work", str(tmp_path / "work"), "--config", str(cfgpath),
                          "--plots", str(tmp_path / "plots")],
                         cwd=ROOT, capture_output=True, text=True, timeout=400)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout)
    assert set(res) >= CONTRACT | {"by_speed", "by_size", "potholes", "commit"}
    fig = res["pipelines"]["fusion"]
    assert fig is not None and fig["truth"] == 2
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
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(plots.FILES)
