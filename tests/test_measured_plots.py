"""tools/sim/plots.py and `pothole eval --plots`: the PNGs from eval rows (built by the real matcher)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from measured_fixtures import eval_result, truth_and_found

from tools.sim import plots

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"

needs_matplotlib = pytest.mark.skipif(not plots.available(), reason="matplotlib (the extra 'plots') not installed")


@needs_matplotlib
def test_write_plots_makes_the_four_pngs(tmp_path: Path) -> None:
    paths = plots.write_plots(eval_result(mono_ran=True), tmp_path / "p")
    assert [p.name for p in paths] == list(plots.FILES)
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, p


def test_rows_carry_signed_errors_of_the_paired_found_pothole() -> None:
    rows = eval_result()["potholes"]
    assert len(rows) == 6  # 3 true potholes x 2 drives
    missed = [r for r in rows if not r["matched"]]
    assert {r["size_class"] for r in missed} == {"small"} and all(r["depth_found_m"] is None for r in missed)
    hit = [r for r in rows if r["matched"] and r["speed_mph"] == 30.0]  # scale 1: +10 % depth, -5 % area, +20 % vol
    for r in hit:
        assert r["depth_err_pct"] == pytest.approx(10.0)
        assert r["area_err_pct"] == pytest.approx(-5.0)
        assert r["volume_err_pct"] == pytest.approx(20.0)
        assert r["depth_err_mm"] == pytest.approx(r["depth_true_m"] * 100.0)


@needs_matplotlib
def test_plots_cli_from_json_and_its_errors(tmp_path: Path) -> None:
    (tmp_path / "eval.json").write_text(json.dumps(eval_result()))
    out = subprocess.run(
        [sys.executable, "-m", "tools.sim.plots", str(tmp_path / "eval.json"), str(tmp_path / "p")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.split()) == 4
    (tmp_path / "bad.json").write_text(json.dumps({"pipelines": {}}))
    out = subprocess.run(
        [sys.executable, "-m", "tools.sim.plots", str(tmp_path / "bad.json"), str(tmp_path / "q")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "bad.json" in out.stderr and "potholes" in out.stderr


@needs_matplotlib
def test_eval_truth_found_with_plots(tmp_path: Path) -> None:
    tr, found = truth_and_found(scale=1.0)
    (tmp_path / "truth.json").write_text(json.dumps(tr))
    (tmp_path / "found.json").write_text(json.dumps(found))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "eval",
            "--truth",
            str(tmp_path / "truth.json"),
            "--found",
            str(tmp_path / "found.json"),
            "--json",
            "--plots",
            str(tmp_path / "p"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    fig = json.loads(out.stdout)
    assert fig["matched"] == 2 and fig["false_positives"] == 1
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == sorted(plots.FILES)


def test_without_matplotlib_eval_still_works_and_plots_fail_first(tmp_path: Path) -> None:
    tr, found = truth_and_found(scale=1.0)
    (tmp_path / "truth.json").write_text(json.dumps(tr))
    (tmp_path / "found.json").write_text(json.dumps(found))
    argv = ["eval", "--truth", str(tmp_path / "truth.json"), "--found", str(tmp_path / "found.json"), "--json"]
    no_mpl = (
        "import sys; sys.modules['matplotlib'] = None; from edge.cli.main import main; sys.exit(main(sys.argv[1:]))"
    )
    out = subprocess.run([sys.executable, "-c", no_mpl, *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["matched"] == 2
    out = subprocess.run(
        [sys.executable, "-c", no_mpl, *argv, "--plots", str(tmp_path / "p")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "matplotlib" in out.stderr and out.stdout == ""
    assert not (tmp_path / "p").exists()
