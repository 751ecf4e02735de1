"""A CPU limit for a simulated run (`pothole eval --cpus N`, `pothole demo --cpus N`): which CPUs the vehicle's
processes get, the ``preexec_fn`` that confines a child to them, and what a running process is allowed.

The vehicle gets the N highest-numbered CPUs this process may use (``os.sched_getaffinity(0)``); the simulator
(``sim play``) runs on the rest, so the vehicle has its N CPUs to itself. N must be smaller than the CPUs
available: with all of them the simulator would compete with the vehicle and the limit would mean nothing.
The affinity is set in the child between fork and exec (``preexec_fn``), so every thread it later starts
(Zenoh's, onnxruntime's, OpenCV's) inherits it. Linux only (``sched_setaffinity``, ``/proc``).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterable
from pathlib import Path

PROC = Path("/proc")


class CpuLimitError(ValueError):
    """A CPU limit that cannot be applied (says what was asked and what is available)."""


def available_cpus() -> frozenset[int]:
    """The CPUs this process may run on."""
    if not hasattr(os, "sched_getaffinity"):
        raise CpuLimitError("--cpus needs Linux (os.sched_getaffinity is not available here)")
    return frozenset(os.sched_getaffinity(0))


def format_cpus(cpus: Iterable[int]) -> str:
    """A CPU set as a comma list in ascending order: ``{3, 1}`` -> ``"1,3"``."""
    return ",".join(str(c) for c in sorted(cpus))


def parse_cpu_list(text: str) -> frozenset[int]:
    """A kernel CPU list (``Cpus_allowed_list``, taskset -c): ``"0-2,5"`` -> ``{0, 1, 2, 5}``."""
    out: set[int] = set()
    for part in text.strip().split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise CpuLimitError(f"not a CPU list: {text!r} (expected e.g. 0-2,5)") from None
        if first < 0 or last < first:
            raise CpuLimitError(f"not a CPU list: {text!r} (range {part!r})")
        out.update(range(first, last + 1))
    if not out:
        raise CpuLimitError(f"not a CPU list: {text!r} (empty)")
    return frozenset(out)


def vehicle_cpus(n: int | None, available: frozenset[int] | None = None) -> frozenset[int] | None:
    """The CPUs the vehicle's processes get under ``--cpus n`` (None: no limit): the ``n`` highest-numbered of
    ``available`` (default: this process's). CpuLimitError when n < 1 or n is not smaller than what is
    available."""
    if n is None:
        return None
    avail = sorted(available if available is not None else available_cpus())
    if n < 1:
        raise CpuLimitError(f"--cpus {n}: must be at least 1")
    if n >= len(avail):
        raise CpuLimitError(
            f"--cpus {n}: must be smaller than the {len(avail)} CPU(s) available to this process "
            f"({format_cpus(avail)}), so that the simulator runs outside the vehicle's CPUs"
        )
    return frozenset(avail[-n:])


def confine(cpus: frozenset[int] | None) -> Callable[[], None] | None:
    """The ``preexec_fn`` that confines a child (and every thread it starts) to ``cpus``; None for no limit."""
    if cpus is None:
        return None
    return functools.partial(os.sched_setaffinity, 0, cpus)


def cpus_allowed(pid: int, proc: Path = PROC) -> frozenset[int] | None:
    """The CPUs any thread of process ``pid`` may run on (the union of its threads' ``Cpus_allowed_list``);
    None when the process is gone or cannot be read."""
    out: set[int] = set()
    try:
        tasks = list((proc / str(pid) / "task").iterdir())
    except OSError:
        return None
    for task in tasks:
        try:
            text = (task / "status").read_text()
        except OSError:
            continue  # a thread that has just exited
        for line in text.splitlines():
            if line.startswith("Cpus_allowed_list:"):
                out |= parse_cpu_list(line.split(":", 1)[1])
    return frozenset(out) if out else None
