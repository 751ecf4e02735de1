"""The base of every long-running process: config, logging, bus, health, systemd notify, clean stop.

A process is a worker function run by :func:`run_process`. The worker loops until ``proc.running`` is
false, waits for input with bounded timeouts, and calls ``proc.progress()`` each time round its loop: that
is what sends WATCHDOG=1, so a stuck worker stops the pings and systemd kills it. READY=1 is sent once the
Zenoh session, the liveliness token and the health publisher are up (a missing device is a health state,
not a reason to withhold READY). SIGTERM/SIGINT stop the process within 2 s with the session closed.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType

import zenoh

from edge import keys
from edge.bus import Bus
from edge.config import Config
from edge.health import HealthTracker
from edge.logs import setup_logging
from edge.messages import Health
from edge.sdnotify import Notifier

log = logging.getLogger("edge.runtime")

STOP_GRACE_S = 1.5
HEALTH_PERIOD_S = 1.0


class Process:
    """What a worker sees of its process: the config, the bus, its health, the stop flag."""

    def __init__(self, name: str, cfg: Config, notifier: Notifier | None = None) -> None:
        self.name = name
        self.cfg = cfg
        self.vehicle = cfg.vehicle.id
        self.health = HealthTracker()
        self.notifier = notifier or Notifier()
        self.stop_event = threading.Event()
        self.started_mono = time.monotonic()
        self.last_progress_mono = time.monotonic()
        self._last_ping = 0.0
        self._progressed = False
        self.bus: Bus | None = None

    @property
    def running(self) -> bool:
        return not self.stop_event.is_set()

    def require_bus(self) -> Bus:
        if self.bus is None:
            raise RuntimeError("the bus is not open yet")
        return self.bus

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds`` unless stopping; True while the process should go on."""
        return not self.stop_event.wait(seconds)

    def progress(self) -> None:
        """The worker made progress: feed the systemd watchdog (rate-limited)."""
        now = time.monotonic()
        self.last_progress_mono = now
        self._progressed = True
        wd = self.notifier.watchdog_s
        if wd is not None and now - self._last_ping >= wd / 4:
            self.notifier.notify("WATCHDOG=1")
            self._last_ping = now

    def stalled_for(self) -> float:
        return time.monotonic() - self.last_progress_mono

    def stop(self) -> None:
        self.stop_event.set()


Worker = Callable[[Process], None]


class _HealthPublisher:
    """Publishes the process's health: at 1 Hz while it runs, and once more after the worker has stopped (the
    final counters, real time included, for whoever records the run)."""

    def __init__(self, proc: Process, bus: Bus) -> None:
        self.proc = proc
        # reliable, not latest-wins: the last message of a process must not be dropped by congestion
        self.pub = bus.publisher(keys.health(proc.vehicle, proc.name), Health)
        self.seq = 0
        self.stall_limit = max(3.0, 2 * (proc.notifier.watchdog_s or 0.0))

    def loop(self) -> None:
        while True:
            self.publish()
            if self.proc.stop_event.wait(HEALTH_PERIOD_S):
                return

    def publish(self) -> None:
        proc = self.proc
        inputs, outputs, errors, last_error, device, state, status = proc.health.snapshot()
        if proc.stop_event.is_set():
            state = "stopping"
        elif proc.stalled_for() > self.stall_limit:
            state, status = "error", f"worker stalled for {proc.stalled_for():.1f} s"
        msg = Health(
            stamp_ns=time.time_ns(),
            recv_mono_ns=time.monotonic_ns(),
            seq=self.seq,
            source=proc.name,
            process=proc.name,
            state=state,
            pid=os.getpid(),
            uptime_s=round(time.monotonic() - proc.started_mono, 3),
            device_state=device,
            input_rates=inputs,
            output_rates=outputs,
            errors=errors,
            last_error=last_error,
            status=status,
            realtime=proc.health.realtime,
        )
        try:
            self.pub.put(msg)
        except zenoh.ZError as exc:
            log.warning("health publish failed: %s", exc)
        self.seq += 1


def run_process(name: str, cfg: Config, worker: Worker, *, log_level: str = "INFO") -> int:
    """Run ``worker`` as the process ``name`` until SIGTERM/SIGINT or until it returns. Exit status."""
    setup_logging(name, log_level)
    proc = Process(name, cfg)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        proc.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        bus = Bus(cfg, name)
    except zenoh.ZError as exc:
        log.error("cannot open the Zenoh session: %s", exc)
        return 1
    proc.bus = bus
    bus.declare_token(keys.liveliness(proc.vehicle, name))
    health = _HealthPublisher(proc, bus)
    health_thread = threading.Thread(target=health.loop, name="health", daemon=True)
    health_thread.start()

    failure: list[BaseException] = []

    def work() -> None:
        try:
            worker(proc)
        except Exception as exc:
            failure.append(exc)
            log.exception("worker failed: %s", exc)
        finally:
            proc.stop()

    proc.health.set_state("ok")
    proc.notifier.notify("READY=1", f"STATUS={name} running", f"MAINPID={os.getpid()}")
    log.info("ready vehicle=%s pid=%d shared_memory=%s", proc.vehicle, os.getpid(), bus.shared_memory)
    worker_thread = threading.Thread(target=work, name="worker", daemon=True)
    worker_thread.start()
    while not proc.stop_event.wait(0.2):
        pass
    proc.notifier.notify("STOPPING=1", f"STATUS={name} stopping")
    worker_thread.join(STOP_GRACE_S)
    if worker_thread.is_alive():
        log.error("worker did not stop within %.1f s; exiting anyway", STOP_GRACE_S)
    health_thread.join(0.5)
    if not health_thread.is_alive():
        health.publish()  # the final counters (the worker has returned, or its grace is over)
    bus.close()
    proc.notifier.close()
    status = 1 if failure or worker_thread.is_alive() else 0
    log.info("stopped status=%d", status)
    _exit_now(status)
    return status  # pragma: no cover - not reached


def _exit_now(status: int) -> None:
    """Leave without interpreter finalisation.

    Native threads of Zenoh (and of onnxruntime, OpenCV) can still be inside a callback into Python when the
    interpreter finalises, and a daemon thread killed there aborts the process ("exception not rethrown",
    SIGABRT) after a clean stop. Everything that matters is closed above; flush and exit with the status.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(status)
