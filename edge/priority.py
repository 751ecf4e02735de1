"""CPU priority of each process: which ones give way when the vehicle computer is short of CPU.

Fusion takes every sweep in order (a FIFO: a dropped sweep is a gap in the road map and a pothole missed) and the
drivers must drain their sockets and serial lines, so they run at the default priority. The camera services work
on the newest frame (latest wins) and shed frames when behind, and sync is background work: they are niced. The
systemd units carry the same ``Nice=`` (tests/test_systemd_install.py checks it); the development launcher and
the simulated-drive runs apply it to the children they start.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger("edge.priority")

NICE: dict[str, int] = {
    "service-mono": 5,
    "service-detector": 5,
    "service-sync": 10,
}


def nice_of(process: str) -> int:
    """The niceness a process runs at (0: the default)."""
    return NICE.get(process, 0)


def apply_nice(process: str, pid: int) -> None:
    """Lower the priority of the child ``pid`` running ``process`` to its niceness (a no-op at 0). A child
    that is already gone, or a system that refuses, is logged and otherwise left alone."""
    n = nice_of(process)
    if n <= 0:
        return
    try:
        os.setpriority(os.PRIO_PROCESS, pid, n)
    except OSError as exc:
        log.warning("cannot set nice %d on %s pid=%d: %s", n, process, pid, exc)
