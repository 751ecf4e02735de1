"""CPU time of a process tree, sampled from /proc: which process of the system used how much of a core.

:class:`CpuSampler` is a thread that reads ``/proc/<pid>/stat`` (utime + stime, in clock ticks) of every
descendant of a root process at a fixed interval and keeps each one's samples with the monotonic time they
were taken. A process is named from its command line (``python -m edge driver velodyne --name roof`` is
``driver-velodyne-roof``, the system's own process names). :func:`cpu_between` and :func:`window_pct` turn
the samples into CPU seconds and percent of one core over a time window. Linux only; no dependency.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

PROC = Path("/proc")
ROOT_LABEL = "harness"
CLK_TCK = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0


@dataclass(frozen=True)
class StatLine:
    """The fields of /proc/<pid>/stat this module uses."""

    pid: int
    ppid: int
    cpu_s: float  # utime + stime
    start_ticks: int  # starttime: with pid, one process's identity (pids are reused)


def parse_stat(text: str) -> StatLine:
    """Parse one /proc/<pid>/stat line (the command name in parentheses may hold spaces and parentheses)."""
    head, _, rest = text.rpartition(")")
    if not _:
        raise ValueError(f"not a /proc stat line: {text[:80]!r}")
    pid = int(head.split("(", 1)[0])
    f = rest.split()
    # f[0] is field 3 (state): field n is f[n - 3]
    return StatLine(pid=pid, ppid=int(f[1]), cpu_s=(int(f[11]) + int(f[12])) / CLK_TCK, start_ticks=int(f[19]))


def read_stat(pid: int) -> StatLine | None:
    """The stat of ``pid``, or None when it has exited (or cannot be read)."""
    try:
        return parse_stat((PROC / str(pid) / "stat").read_text())
    except (OSError, ValueError, IndexError):
        return None


def read_cmdline(pid: int) -> list[str]:
    try:
        raw = (PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def process_label(argv: list[str]) -> str:
    """The system's name of a process from its command line: ``driver-KIND-NAME``, ``service-KIND``,
    ``sim-play``, other ``pothole CMD`` as ``pothole-CMD``; anything else by its program's file name."""
    args: list[str] = []
    if "-m" in argv:
        i = argv.index("-m")
        if argv[i + 1 : i + 2] == ["edge"]:
            args = argv[i + 2 :]
    elif argv and Path(argv[0]).name == "pothole":
        args = argv[1:]
    elif len(argv) > 1 and Path(argv[1]).name == "pothole":
        args = argv[2:]
    if not args:
        return Path(argv[0]).name if argv else "?"
    if args[0] == "driver" and len(args) > 1:
        name = args[args.index("--name") + 1] if "--name" in args[:-1] else "?"
        return f"driver-{args[1]}-{name}"
    if args[0] == "service" and len(args) > 1:
        return f"service-{args[1]}"
    if args[0] == "sim" and len(args) > 1:
        return f"sim-{args[1]}"
    return f"pothole-{args[0]}"


def descendants(root: int) -> set[int]:
    """Every live process below ``root`` in the process tree."""
    parent: dict[int, int] = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            st = read_stat(int(entry.name))
            if st is not None:
                parent[st.pid] = st.ppid
    out: set[int] = set()
    frontier = {root}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier and p not in out}
        out |= frontier
    return out


@dataclass
class Track:
    """One process's samples: (monotonic s, cpu s)."""

    label: str
    pid: int
    samples: list[tuple[float, float]] = field(default_factory=list)

    @property
    def first_seen(self) -> float:
        return self.samples[0][0]

    @property
    def last_seen(self) -> float:
        return self.samples[-1][0]

    def cpu_at(self, t: float) -> float:
        """CPU seconds used by time ``t`` (the last sample at or before it; 0 before the first)."""
        value = 0.0
        for ts, cpu in self.samples:
            if ts > t:
                break
            value = cpu
        return value


class CpuSampler:
    """Samples the CPU time of every descendant of ``root`` (default: this process) every ``interval_s``.

    With ``include_root`` the root itself is sampled too, as ``harness``. Use as a context manager; the
    samples of processes that exit stay (their last sample is their total, up to one interval short)."""

    def __init__(self, root: int | None = None, interval_s: float = 0.1, include_root: bool = False) -> None:
        self.root = os.getpid() if root is None else root
        self.interval_s = interval_s
        self.include_root = include_root
        self.tracks: dict[tuple[int, int], Track] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="cpu-sampler", daemon=True)

    def __enter__(self) -> CpuSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def sample_once(self) -> None:
        now = time.monotonic()
        pids = descendants(self.root) | ({self.root} if self.include_root else set())
        for pid in pids:
            st = read_stat(pid)
            if st is None:
                continue
            key = (pid, st.start_ticks)
            track = self.tracks.get(key)
            if track is None:
                label = ROOT_LABEL if pid == self.root else process_label(read_cmdline(pid))
                track = self.tracks[key] = Track(label, pid)
            track.samples.append((now, st.cpu_s))

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.sample_once()
            self._stop.wait(self.interval_s)

    def by_label(self, label: str) -> list[Track]:
        return [t for t in self.tracks.values() if t.label == label]


def cpu_between(track: Track, t0: float, t1: float) -> float:
    """CPU seconds ``track`` used between monotonic times t0 and t1."""
    return max(0.0, track.cpu_at(t1) - track.cpu_at(t0))


def window_pct(tracks: list[Track], t0: float, t1: float, step_s: float = 1.0) -> list[float]:
    """Total CPU of ``tracks`` in consecutive windows of ``step_s`` between t0 and t1, % of one core each."""
    out: list[float] = []
    t = t0
    while t + step_s <= t1 + 1e-9:
        used = sum(cpu_between(tr, t, t + step_s) for tr in tracks)
        out.append(100.0 * used / step_s)
        t += step_s
    return out
