"""`pothole eval --cpus 1 --hog` on one short real drive (2 potholes, fusion): every vehicle process ran confined
to one CPU with all its threads, `sim play` on the others, the hog beside the vehicle; each drive reports every
process's final real-time counters and the run its `realtime_summary`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from harness import make_config

from tools.sim.realtime import drive_summary

ROOT = Path(__file__).resolve().parents[1]
AVAILABLE = frozenset(os.sched_getaffinity(0))
COUNTERS = {"unit", "received", "processed", "dropped", "shed", "published", "lag_max_s", "final"}


@pytest.mark.slow
@pytest.mark.skipif(len(AVAILABLE) < 2, reason="needs at least two CPUs")
def test_eval_on_one_cpu_beside_a_hog_reports_how_every_process_kept_up(tmp_path: Path) -> None:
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
            "--cpus",
            "1",
            "--hog",
            "--work",
            str(tmp_path / "work"),
            "--config",
            str(cfgpath),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=500,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout)
    cpu = max(AVAILABLE)
    summary = res["realtime_summary"]
    assert summary["cpus"] == 1 and summary["confined"] is True and summary["hog"] is True
    assert set(summary) >= {"sweeps_dropped", "frames_received", "frames_processed", "lag_max_s", "cpus"}
    drive = res["drives"][0]
    assert drive["play_rc"] == 0 and drive["cpus"] == [cpu] and drive["sim_cpus"] == sorted(AVAILABLE - {cpu})
    assert drive["hog_cpus"] == [cpu]
    started = set(drive["processes"])
    assert {"driver-velodyne-roof", "service-fusion", "service-tracker"} <= started
    # every process: in `realtime` (null when it reported no counters), and read from /proc on the one CPU
    assert started <= set(drive["realtime"])
    assert set(drive["affinity"]) == set(drive["realtime"])
    for name in drive["realtime"]:
        assert drive["affinity"][name] == [cpu], (name, drive["affinity"])
    for name, row in drive["realtime"].items():
        assert row is None or set(row) == COUNTERS, (name, row)
    # the summary is the drive's own figures (one drive)
    one = drive_summary(drive["realtime"])
    for key in ("sweeps_dropped", "frames_received", "frames_processed", "lag_max_s"):
        assert summary[key] == one[key], key
    fusion, lidar = drive["realtime"]["service-fusion"], drive["realtime"]["driver-velodyne-roof"]
    if fusion is not None and lidar is not None:  # the services that fill RealTime: their counts add up
        assert lidar["published"] > 0 and isinstance(summary["sweeps_dropped"], int)
        assert summary["sweeps_dropped"] >= fusion["dropped"]
    else:
        assert summary["sweeps_dropped"] is None  # unknown, never 0
