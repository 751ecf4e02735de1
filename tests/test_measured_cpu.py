"""tools/bench/system_cpu.py: CPU time of real child processes from /proc."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from tools.bench import system_cpu
from tools.bench.system_cpu import CpuSampler, Track, cpu_between, parse_stat, process_label, window_pct

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")


def test_parse_stat_with_a_command_name_holding_spaces_and_parentheses() -> None:
    tail = " ".join(["S", "77"] + ["0"] * 9 + ["250", "50"] + ["0"] * 6 + ["12345"] + ["0"] * 20)
    st = parse_stat(f"4242 (we (ird) name) {tail}")
    assert (st.pid, st.ppid, st.start_ticks) == (4242, 77, 12345)
    assert st.cpu_s == pytest.approx(300 / system_cpu.CLK_TCK)
    with pytest.raises(ValueError):
        parse_stat("garbage")


def test_process_labels_are_the_system_names() -> None:
    py = sys.executable
    assert (
        process_label([py, "-m", "edge", "driver", "velodyne", "--name", "roof", "--config", "x"])
        == "driver-velodyne-roof"
    )
    assert process_label([py, "-m", "edge", "service", "fusion", "--config", "x"]) == "service-fusion"
    assert process_label([py, "-m", "edge", "sim", "play", "DIR"]) == "sim-play"
    assert process_label(["/usr/bin/pothole", "bench"]) == "pothole-bench"
    assert process_label(["/bin/sleep", "1"]) == "sleep"
    assert process_label([]) == "?"


def test_sampler_sees_a_busy_child_and_not_an_idle_one() -> None:
    busy = [
        sys.executable,
        "-c",
        "import time\nt=time.process_time()\nwhile time.process_time()-t<0.8: pass",
        "-m",
        "edge",
        "service",
        "busy",
    ]
    with CpuSampler(interval_s=0.05) as sampler:
        procs = [subprocess.Popen(busy), subprocess.Popen(["sleep", "1.2"])]
        for p in procs:
            p.wait(30)
        time.sleep(0.1)
    labels = {t.label: t for t in sampler.tracks.values()}
    assert {"service-busy", "sleep"} <= set(labels)
    b, s = labels["service-busy"], labels["sleep"]
    assert b.samples[-1][1] >= 0.5  # up to one interval short of its 0.8 s
    assert s.samples[-1][1] < 0.05
    assert cpu_between(b, b.first_seen, b.last_seen) == pytest.approx(b.samples[-1][1] - b.samples[0][1])


def test_cpu_windows() -> None:
    tr = Track("x", 1, [(0.0, 0.0), (1.0, 0.5), (2.0, 1.5), (3.0, 1.5)])
    assert tr.cpu_at(-1.0) == 0.0 and tr.cpu_at(1.5) == 0.5 and tr.cpu_at(9.0) == 1.5
    assert window_pct([tr], 0.0, 3.0) == pytest.approx([50.0, 100.0, 0.0])
    assert window_pct([tr, tr], 0.0, 2.0, step_s=2.0) == pytest.approx([150.0])
