"""tools/measured.py: the README's "Measured" section from eval and bench JSON (fixtures built by the real
matcher and evaluate code in measured_fixtures.py), through its command line in a real process."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

from measured_fixtures import bench_result, eval_result

from tools import measured
from tools.sim.evaluate import goal_class_table

ROOT = Path(__file__).resolve().parents[1]

README = """# Project

Intro text.

## Layout

| a | b |
|---|---|

## Measured

old numbers that must go

### old sub-heading

## Status

The end.
"""


def _write(tmp_path: Path, ev: dict[str, object], bench: dict[str, object], readme: str = README) -> list[str]:
    (tmp_path / "eval.json").write_text(json.dumps(ev))
    (tmp_path / "bench.json").write_text(json.dumps(bench))
    (tmp_path / "README.md").write_text(readme)
    return [
        "--eval",
        str(tmp_path / "eval.json"),
        "--bench",
        str(tmp_path / "bench.json"),
        "--readme",
        str(tmp_path / "README.md"),
        "--commit",
        "abc1234",
    ]


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.measured", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
    )


def test_section_replaced_in_place_with_the_figures_and_the_rest_kept(tmp_path: Path) -> None:
    ev, bench = eval_result(), bench_result()
    out = _run(_write(tmp_path, ev, bench))
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "README.md").read_text()
    before, after = README.split("## Measured")[0], README.split("## Status")[1]
    assert text.startswith(before) and text.endswith("## Status" + after)
    assert "old numbers" not in text and "old sub-heading" not in text
    sec = text[text.index("## Measured") : text.index("## Status")]
    assert "`abc1234`" in sec
    fusion = ev["pipelines"]["fusion"]
    # 2 of 3 potholes matched per drive, 2 drives: recall 4/6 with its Wilson interval, from the matcher
    assert fusion["recall"] == 4 / 6
    lo, hi = fusion["recall_ci"]
    assert f"{4 / 6:.3f} ({lo:.2f}-{hi:.2f})" in sec
    assert f"{fusion['volume_err_pct_mean']:.1f} %" in sec
    assert "not run" in sec  # mono is null
    assert "mean IoU 0.843" in sec and "4.26 %" in sec and "< 20 %" in sec and "RTX 3060" in sec
    assert "31.0 ms a frame median" in sec  # mono.service_frame: median of 30, 31, 50 ms
    assert "| `velodyne.broken` | failed |" in sec and "no / socket" in sec  # a pipe would break the table
    assert "| driver-velodyne-roof | 7.5 % | 0.5 % |" in sec
    assert "| sim-play (not the system) | 4.0 % | 2.0 % |" in sec
    assert "| **against 2 cores** | 33.9 % |" in sec
    assert "pothole eval --drives 1 --speeds 30,50 --potholes 3 --json > eval.json" in sec  # beside the README
    # every table row has the same number of cells as its header
    for block in sec.split("\n\n"):
        rows = [ln for ln in block.splitlines() if ln.startswith("|")]
        if rows:
            assert len({ln.count(" | ") for ln in rows if not ln.startswith("|---")}) == 1, block


def test_rerun_is_idempotent_and_a_missing_section_goes_before_status(tmp_path: Path) -> None:
    plain = README.replace("## Measured\n\nold numbers that must go\n\n### old sub-heading\n\n", "")
    args = _write(tmp_path, eval_result(mono_ran=True), bench_result(), plain)
    assert _run(args).returncode == 0
    first = (tmp_path / "README.md").read_text()
    assert first.index("## Layout") < first.index("## Measured") < first.index("## Status")
    assert first.count("## Measured") == 1
    assert _run(args).returncode == 0
    assert (tmp_path / "README.md").read_text() == first
    assert "not run" not in first.split("### Beside")[0]  # mono ran this time


def test_section_at_the_end_of_the_file() -> None:
    new = "## Measured\n\nx\n\n"
    assert measured.replace_section("# T\n\n## Measured\n\nold\n", new) == "# T\n\n## Measured\n\nx\n"
    assert measured.replace_section("# T\n", new) == "# T\n\n" + new


def test_bad_inputs_exit_2_naming_the_file(tmp_path: Path) -> None:
    args = _write(tmp_path, eval_result(), bench_result())
    (tmp_path / "eval.json").write_text('{"pipelines": {}}')
    out = _run(args)
    assert out.returncode == 2 and "eval.json" in out.stderr and "speeds_mph" in out.stderr
    (tmp_path / "bench.json").write_text("not json")
    (tmp_path / "eval.json").write_text(json.dumps(eval_result()))
    out = _run(args)
    assert out.returncode == 2 and "bench.json" in out.stderr
    assert (tmp_path / "README.md").read_text() == README  # nothing written


def test_plots_are_linked_only_when_present(tmp_path: Path) -> None:
    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "error_vs_speed.png").write_bytes(b"\x89PNG")
    args = _write(tmp_path, eval_result(), bench_result())
    assert _run([*args, "--plots", "plots"]).returncode == 0
    text = (tmp_path / "README.md").read_text()
    assert "](plots/error_vs_speed.png)" in text and "depth_found_vs_true.png" not in text
    assert "--plots plots > eval.json" in text


def test_commit_comes_from_git() -> None:
    commit = measured.git_commit()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    assert commit == (head.stdout.strip() or None)


def test_goal_class_table_scores_the_brief_goals_and_splits_water() -> None:
    """The goal class leaves out the small pothole (0.2 m), splits dry from water-filled, and counts a depth as
    within the goal by 5 mm or by 10 %; the fusion label names detector boxes only when the run used them."""
    ev = eval_result()
    rows = [r for r in ev["potholes"] if r["pipeline"] == "fusion"]
    goal = [r for r in rows if r["diameter_m"] >= 0.3]
    assert len(goal) == 4 and all(r["matched"] for r in goal)
    for r, (mm, pct, water) in zip(
        goal, ((3.0, 30.0, False), (12.0, 9.0, False), (12.0, 15.0, True), (-40.0, -50.0, True)), strict=True
    ):
        r["depth_err_mm"], r["depth_err_pct"], r["water_filled"] = mm, pct, water
    ev["by_goal_class"] = {"fusion": goal_class_table(rows)}
    table = "\n".join(measured.goal_table(ev))
    assert "| fusion (LiDAR): goal class | 4 | 1.000 (0.51-1.00) | 16.8 mm / 26.0 % | 50.0 % |" in table
    assert "| fusion (LiDAR): dry | 2 | 1.000 (0.34-1.00) | 7.5 mm / 19.5 % | 100.0 % |" in table
    assert "| fusion (LiDAR): water-filled | 2 | 1.000 (0.34-1.00) | 26.0 mm / 32.5 % | 0.0 % |" in table
    ev["detector"] = True
    assert "fusion (LiDAR + detector boxes): goal class" in "\n".join(measured.goal_table(ev))


def test_placed_by_truth_sits_beside_the_gnss_placed_records() -> None:
    ev = eval_result()
    assert measured.placed_table(ev) == []  # an eval without it: no table, no heading
    placed = copy.deepcopy(ev["pipelines"]["fusion"])
    placed["recall"], placed["recall_ci"], placed["false_positives"] = 1.0, [0.5, 1.0], 0
    ev["placed_by_truth"] = {"fusion": placed}
    rows = measured.placed_table(ev)
    assert rows[2].startswith("| fusion (LiDAR) | the true pose | 1.000 (0.50-1.00) |")
    gnss = ev["pipelines"]["fusion"]["recall"]
    assert rows[3].startswith(f"| fusion (LiDAR) | GNSS, through the tracker | {gnss:.3f}")
    assert "placed_by_truth" in measured.section(ev, bench_result(), "abc1234", False, None, [])
