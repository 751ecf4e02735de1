"""`pothole replay can FILE --interface I --channel C [--rate R]`: a CAN log back onto a bus.

FILE is anything python-can's LogReader reads (candump .log, .asc, .blf, ...); frames are paced at their
recorded times divided by --rate (as python-can's MessageSync does: gaps longer than --skip seconds are
shortened) and sent in batches of the frames that are due together (one write to the fake adapter per batch,
so a fast replay is not limited by a system call per frame).
With ``--interface slcan`` and a channel path that does not exist, a fake slcan adapter
(tools/slcan_adapter.py) is created on a pseudo-terminal with that path as its symlink; the path is printed
on stdout and the frames are sent once the driver has opened the channel. Otherwise the frames are sent on
the real interface (an slcan adapter, socketcan, ...).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import FrameType

import can

from tools.slcan_adapter import FakeSlcanAdapter

log = logging.getLogger("tools.replay_can")

BATCH_FRAMES = 256  # at most this many frames in one write
SLEEP_MIN_S = 1e-4  # shorter waits are not slept


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="pothole replay can", description=__doc__.splitlines()[0])
    p.add_argument("file", help="candump .log, .asc, .blf (python-can LogReader)")
    p.add_argument("--interface", required=True, help="python-can interface (slcan, socketcan, ...)")
    p.add_argument("--channel", required=True, help="the interface's channel; for slcan a serial path")
    p.add_argument("--bitrate", type=int, default=500_000)
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (10 = ten times faster)")
    p.add_argument("--skip", type=float, default=60.0, help="recorded gaps longer than this (s) are skipped")
    p.add_argument("--limit", type=int, default=None, help="send only the first N frames")
    p.add_argument("--log-channel", default=None, help="send only frames the log recorded on this channel (can1)")
    p.add_argument("--wait-open-s", type=float, default=60.0, help="fake adapter: how long to wait for the driver")
    p.add_argument("--linger-s", type=float, default=1.0, help="fake adapter: keep it plugged in this long after")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    if args.rate <= 0:
        p.error("--rate must be > 0")
    return args


def frames(path: str, rate: float, limit: int | None, log_channel: str | None) -> Iterator[can.Message]:
    """The log's frames with timestamps compressed by ``rate`` (so they play ``rate`` times faster)."""
    first: float | None = None
    n = 0
    for msg in can.LogReader(path):
        if msg.is_error_frame or (log_channel is not None and str(msg.channel) != log_channel):
            continue
        if limit is not None and n >= limit:
            return
        if first is None:
            first = msg.timestamp
        msg.timestamp = first + (msg.timestamp - first) / rate
        n += 1
        yield msg


def paced(msgs: Iterable[can.Message], skip_s: float, max_frames: int = BATCH_FRAMES) -> Iterator[list[can.Message]]:
    """The frames in batches, each yielded once its frames are due (frame k at the start + its timestamp's offset
    from the first; a wait longer than ``skip_s`` is cut to ``skip_s``, as MessageSync's ``skip``)."""
    start = time.perf_counter()
    first: float | None = None
    skipped = 0.0
    batch: list[can.Message] = []
    for msg in msgs:
        if first is None:
            first = msg.timestamp
        wake = start + (msg.timestamp - skipped - first)
        wait = wake - time.perf_counter()
        if wait > skip_s:
            skipped += wait - skip_s
            wake -= wait - skip_s
            wait = skip_s
        if batch and (wait > SLEEP_MIN_S or len(batch) >= max_frames):
            yield batch  # what is due goes out before the wait
            batch = []
            wait = wake - time.perf_counter()
        if wait > SLEEP_MIN_S:
            time.sleep(wait)
        batch.append(msg)
    if batch:
        yield batch


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr, format="%(name)s %(levelname)s %(message)s")
    if not Path(args.file).exists():
        log.error("no such log file: %s", args.file)
        return 2
    stopping = False

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    source = paced(frames(args.file, args.rate, args.limit, args.log_channel), args.skip / args.rate)
    sent = 0
    t0 = time.monotonic()
    if args.interface == "slcan" and not Path(args.channel).exists():
        with FakeSlcanAdapter(args.channel) as adapter:
            print(adapter.link, flush=True)
            log.info("fake slcan adapter at %s -> %s; waiting for the host", adapter.link, adapter.pty.slave_name)
            deadline = time.monotonic() + args.wait_open_s
            while not stopping and not adapter.wait_open(0.2):
                if time.monotonic() > deadline:
                    log.error("nobody opened %s within %.1f s", adapter.link, args.wait_open_s)
                    return 1
            t0 = time.monotonic()
            for batch in source:
                if stopping:
                    break
                if not adapter.inject_many(batch):
                    log.warning("host closed the channel; waiting for it to reopen")
                    if not adapter.wait_open(args.wait_open_s):
                        break
                    adapter.inject_many(batch)
                sent += len(batch)
            end = time.monotonic() + args.linger_s
            while not stopping and time.monotonic() < end:
                time.sleep(0.05)
    else:
        with can.Bus(interface=args.interface, channel=args.channel, bitrate=args.bitrate) as bus:
            for batch in source:
                if stopping:
                    break
                for msg in batch:
                    bus.send(msg)
                sent += len(batch)
    log.info("replayed frames=%d seconds=%.2f file=%s", sent, time.monotonic() - t0, args.file)
    return 0
