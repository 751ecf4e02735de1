"""`pothole bench --json`: strict JSON with where it ran, names and --exclude, exit 0 when it completed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _strict(text: str) -> dict[str, object]:
    def no_constant(name: str) -> object:
        raise AssertionError(f"non-standard JSON constant {name}")

    out = json.loads(text, parse_constant=no_constant)
    assert isinstance(out, dict)
    return out


def test_bench_json_selection_and_metadata() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "edge",
            "bench",
            "--json",
            "geometry.",
            "messages.",
            "--exclude",
            "geometry.profile",
            "messages.",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    res = _strict(out.stdout)
    names = [b["name"] for b in res["benchmarks"]]  # type: ignore[attr-defined]
    assert names == ["geometry.fusion_box_2k"]
    row = res["benchmarks"][0]  # type: ignore[index]
    assert row["measured"]["median"] > 0 and row["measured"]["p95"] >= row["measured"]["median"]
    assert row["baseline"]["median"] > 0 and row["ratio"] > 0 and row["wall_s"] > 0
    assert isinstance(res["cores"], int) and res["cores"] >= 1
    assert {"commit", "machine", "python", "started_utc", "wall_s"} <= set(res)


def test_non_finite_figures_become_null() -> None:
    from tools.bench.cli import _finite

    row = {"ratio": float("inf"), "figures": {"a": [1.0, float("nan")], "b": (2, -float("inf"))}, "n": 3}
    assert _finite(row) == {"ratio": None, "figures": {"a": [1.0, None], "b": [2, None]}, "n": 3}
    _strict(json.dumps(_finite(row)))
