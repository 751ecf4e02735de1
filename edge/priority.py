"""CPU priority of each process: which ones give way when the vehicle computer is short of CPU.

Fusion takes every sweep in order (a FIFO: a dropped sweep is a gap in the road map and a pothole missed) and the
drivers must drain their sockets and serial lines, so they run at the default priority. The camera services work
on the newest frame (latest wins) and shed frames when behind, and sync is background work: they are niced. The
systemd units carry the same ``Nice=`` (tests/test_systemd_install.py checks it); the development launcher and
the simulated-drive runs give it to the children they start, before they exec. The values are the process table's
(``edge/processes.py``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable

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


def nice_in_child(process: str) -> Callable[[], None]:
    """The ``preexec_fn`` that gives a child running ``process`` its niceness between fork and exec, when it
    has one thread: every thread it starts later inherits it. (``setpriority`` on a running pid changes only its
    main thread on Linux; the threads it had already started, Zenoh's among them, would keep the default.)"""
    n = nice_of(process)

    def setup() -> None:
        if n > 0:
            os.setpriority(os.PRIO_PROCESS, 0, n)

    return setup
