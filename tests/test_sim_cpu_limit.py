"""tools/sim/cpu_limit.py and tools/sim/hog.py: which CPUs the vehicle gets under `--cpus N`, real children
confined with every thread, the bounded hog; `pothole eval|demo --cpus N` refusing N >= the CPUs available."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from harness import wait_for

from tools.sim.cpu_limit import CpuLimitError, confine, cpus_allowed, parse_cpu_list, vehicle_cpus
from tools.sim.hog import start_hogs, stop_hogs

ROOT = Path(__file__).resolve().parents[1]
AVAILABLE = frozenset(os.sched_getaffinity(0))
needs_two = pytest.mark.skipif(len(AVAILABLE) < 2, reason="needs at least two CPUs")

THREADED_CHILD = """
import threading, time
threads = [threading.Thread(target=time.sleep, args=(30,), daemon=True) for _ in range(3)]
for t in threads:
    t.start()
print("up", flush=True)
time.sleep(30)
"""


def test_the_vehicle_gets_the_highest_cpus_and_never_all_of_them() -> None:
    assert vehicle_cpus(None, frozenset({0, 1})) is None
    assert vehicle_cpus(1, frozenset({0, 1})) == {1}
    assert vehicle_cpus(2, frozenset({0, 1, 2, 3})) == {2, 3}
    assert vehicle_cpus(1, frozenset({4, 9, 7})) == {9}
    with pytest.raises(CpuLimitError, match=r"--cpus 2: must be smaller than the 2 CPU\(s\) available .*\(0,1\)"):
        vehicle_cpus(2, frozenset({0, 1}))
    with pytest.raises(CpuLimitError, match="--cpus 0: must be at least 1"):
        vehicle_cpus(0, frozenset({0, 1}))


def test_cpu_lists_parse_as_the_kernel_writes_them() -> None:
    assert parse_cpu_list("0-2,5\n") == {0, 1, 2, 5}
    assert parse_cpu_list("3") == {3}
    for bad in ("", "a", "3-1", "-1"):
        with pytest.raises(CpuLimitError, match="not a CPU list"):
            parse_cpu_list(bad)


@needs_two
def test_a_confined_child_and_every_thread_it_starts_stay_on_its_cpus() -> None:
    cpu = max(AVAILABLE)
    child = subprocess.Popen(
        [sys.executable, "-c", THREADED_CHILD], stdout=subprocess.PIPE, text=True, preexec_fn=confine(frozenset({cpu}))
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "up"
        assert len(list(Path(f"/proc/{child.pid}/task").iterdir())) >= 4
        assert cpus_allowed(child.pid) == {cpu}
        assert cpus_allowed(os.getpid()) == AVAILABLE  # the parent is left as it was
    finally:
        child.kill()
        child.wait(10)
    assert cpus_allowed(child.pid) is None  # gone
    assert confine(None) is None


@needs_two
def test_the_hog_runs_confined_and_stops_by_itself() -> None:
    cpu = max(AVAILABLE)
    hogs = start_hogs(frozenset({cpu}), seconds=1.0)
    try:
        assert len(hogs) == 1
        assert wait_for(lambda: cpus_allowed(hogs[0].pid) is not None, 10)
        assert cpus_allowed(hogs[0].pid) == {cpu}
        assert hogs[0].wait(60) == 0  # its own bound, no signal
    finally:
        stop_hogs(hogs)


def test_the_hog_stops_when_its_parent_is_gone() -> None:
    """A parent that starts a hog (bounded at an hour) and dies without stopping it: the hog leaves too."""
    parent = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os; from tools.sim.hog import start_hogs; h = start_hogs(frozenset(os.sched_getaffinity(0)), "
            "3600.0); print(' '.join(str(p.pid) for p in h)); os._exit(0)",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    pids = [int(p) for p in parent.stdout.split()]
    assert len(pids) == len(AVAILABLE)
    assert wait_for(lambda: all(not Path(f"/proc/{p}").exists() for p in pids), 30), pids


@pytest.mark.parametrize("command", ["eval", "demo"])
def test_cpus_not_smaller_than_what_is_available_is_refused(command: str, tmp_path: Path) -> None:
    args = ["--drives", "1", "--work", str(tmp_path)] if command == "eval" else ["--out", str(tmp_path)]
    out = subprocess.run(
        [sys.executable, "-m", "edge", command, *args, "--cpus", str(len(AVAILABLE))],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert f"--cpus {len(AVAILABLE)}: must be smaller than the {len(AVAILABLE)} CPU(s) available" in out.stderr
    assert out.stdout == "" and not (tmp_path / "run").exists()  # refused before anything ran
