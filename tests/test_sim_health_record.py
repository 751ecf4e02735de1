"""tools/sim/health_record.py on a real edge.runtime process (tests/procs/peer.py) started confined to one CPU:
the recorder keeps its final counters (set after the worker stopped: only the runtime's last Health carries
them) and the CPUs its threads were allowed; and system_run's test of "fusion has worked through its sweeps"."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from harness import make_config, tool_bus, wait_for

from edge.messages import Health, RealTime
from tools.sim.cpu_limit import confine
from tools.sim.health_record import HealthRecorder
from tools.sim.system_run import STABLE_S, sweeps_settled

PEER = Path(__file__).resolve().parent / "procs" / "peer.py"
AVAILABLE = frozenset(os.sched_getaffinity(0))


@pytest.mark.skipif(len(AVAILABLE) < 2, reason="needs at least two CPUs")
def test_recorder_keeps_the_final_counters_and_the_cpus_of_every_thread(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    cpu = max(AVAILABLE)
    name = "driver-can-vehicle"
    with tool_bus(cfg) as bus:
        rec = HealthRecorder(bus, affinity_every_s=0.0)
        log = (tmp_path / "peer.log").open("wb")
        peer = subprocess.Popen(
            [sys.executable, str(PEER), str(cfg), name, "pub"],
            stdout=subprocess.DEVNULL,
            stderr=log,
            preexec_fn=confine(frozenset({cpu})),
        )
        try:

            def running() -> bool:
                h = rec.latest().get(name)
                return h is not None and h.realtime is not None and h.realtime.published > 5

            assert wait_for(running, 30), (tmp_path / "peer.log").read_text()
            assert rec.wait_final([name], 0.0) == [name]  # running: no stop message yet
            peer.send_signal(signal.SIGTERM)
            assert peer.wait(10) == 0, (tmp_path / "peer.log").read_text()
        finally:
            if peer.poll() is None:
                peer.kill()
            log.close()
        assert rec.wait_final([name], 10.0) == []
        last, affinity = rec.stop()
    h = last[name]
    assert h.state == "stopping" and h.pid == peer.pid
    assert h.realtime is not None and h.realtime.shedding == "final"
    assert affinity[name] == [cpu]


def _health(process: str, rt: RealTime | None) -> Health:
    return Health(
        stamp_ns=1, recv_mono_ns=1, seq=1, source=process, process=process, state="ok", pid=1, uptime_s=1.0, realtime=rt
    )


def _last(published: int, received: int, processed: int, dropped: int = 0) -> dict[str, Health]:
    return {
        "driver-velodyne-roof": _health("driver-velodyne-roof", RealTime(unit="sweeps", published=published)),
        "service-fusion": _health(
            "service-fusion", RealTime(unit="sweeps", received=received, processed=processed, dropped=dropped)
        ),
    }


def test_fusion_has_settled_when_nothing_more_comes_and_its_backlog_is_done() -> None:
    hist: dict[str, tuple[int, float]] = {}
    assert sweeps_settled(_last(90, 90, 90), hist, 0.0) is False  # counters just seen: not yet known stable
    assert sweeps_settled(_last(90, 90, 90), hist, STABLE_S + 0.1) is True
    hist = {}
    assert sweeps_settled(_last(90, 90, 70), hist, 0.0) is False
    assert sweeps_settled(_last(90, 90, 80), hist, STABLE_S + 0.1) is False  # still working through its FIFO
    assert sweeps_settled(_last(90, 90, 86, dropped=4), hist, STABLE_S + 0.2) is True  # 4 overflowed: done
    hist = {}
    sweeps_settled(_last(80, 80, 80), hist, 0.0)
    assert sweeps_settled(_last(90, 90, 90), hist, STABLE_S + 0.1) is False  # the driver was still publishing
    # scans lost on the way never arrive: settled once the counts stop moving, not once they reach `published`
    hist = {}
    sweeps_settled(_last(90, 85, 85), hist, 0.0)
    assert sweeps_settled(_last(90, 85, 85), hist, STABLE_S + 0.1) is True
    # without counters there is nothing to wait for
    assert sweeps_settled({"service-fusion": _health("service-fusion", None)}, {}, 0.0) is None
    assert sweeps_settled({}, {}, 0.0) is None
