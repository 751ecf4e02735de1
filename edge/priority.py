"""CPU priority of each process: which ones give way when the vehicle computer is short of CPU.

Fusion takes every sweep in order (a FIFO: a dropped sweep is a gap in the road map and a pothole missed) and the
drivers must drain their sockets and serial lines, so they run at the default priority. The camera services work
on the newest frame (latest wins) and shed frames when behind, and sync is background work: they are niced. The
systemd units carry the same ``Nice=`` (tests/test_systemd_install.py checks it); the development launcher and
the simulated-drive runs apply it to the children they start. The values are the process table's
(``edge/processes.py``).
"""

from __future__ import annotations

import logging
import os

from edge.processes import KINDS, UnknownProcessError, lookup

log = logging.getLogger("edge.priority")

# the name pattern of every kind that is niced: service-mono, service-detector, service-sync
NICE: dict[str, int] = {k.pattern: k.nice for k in KINDS if k.nice}


def nice_of(process: str) -> int:
    """The niceness a process runs at (0: the default, and for a name the table does not know)."""
    try:
        return lookup(process).kind.nice
    except UnknownProcessError:
        return 0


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
