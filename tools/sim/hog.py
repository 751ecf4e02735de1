"""A CPU hog for `pothole eval --hog`: a busy loop that competes with the vehicle's processes for their CPUs.

    python -m tools.sim.hog --seconds S [--parent PID]

It spins at the default priority (the same as fusion and the drivers) until ``--seconds`` have passed, its
parent ``--parent`` is gone, or it gets SIGTERM/SIGINT: it is bounded and never outlives the run that started
it. :func:`start_hogs` starts one per CPU of the set, each confined to that set (tools/sim/cpu_limit.py).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import time
from types import FrameType

from tools.sim.cpu_limit import confine

CHECK_EVERY = 200_000  # loop steps between looks at the clock and the parent (about 10 ms of spinning)


def spin(seconds: float, parent: int | None) -> int:
    """Spin until ``seconds`` have passed, ``parent`` is no longer this process's parent, or a signal; the
    number of steps spun."""
    stop = False

    def on_signal(_s: int, _f: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    deadline = time.monotonic() + seconds
    steps = 0
    while not stop and time.monotonic() < deadline and (parent is None or os.getppid() == parent):
        for _ in range(CHECK_EVERY):
            pass
        steps += CHECK_EVERY
    return steps


def start_hogs(cpus: frozenset[int], seconds: float) -> list[subprocess.Popen[bytes]]:
    """One hog per CPU of ``cpus``, each confined to ``cpus``, stopping by itself after ``seconds``."""
    cmd = [sys.executable, "-m", "tools.sim.hog", "--seconds", f"{seconds:g}", "--parent", str(os.getpid())]
    return [
        subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, preexec_fn=confine(cpus))
        for _ in cpus
    ]


def stop_hogs(hogs: list[subprocess.Popen[bytes]]) -> None:
    for h in hogs:
        if h.poll() is None:
            h.terminate()
    for h in hogs:
        try:
            h.wait(5)
        except subprocess.TimeoutExpired:
            h.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                h.wait(5)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.sim.hog", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, required=True, help="stop after this long")
    ap.add_argument("--parent", type=int, default=None, help="stop when this process is no longer the parent")
    args = ap.parse_args(argv)
    if args.seconds <= 0:
        ap.error("--seconds must be > 0")
    spin(args.seconds, args.parent)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
