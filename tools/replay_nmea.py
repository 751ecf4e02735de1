"""`pothole replay nmea FILE --to URL_OR_PTY [--rate R]`: an NMEA recording back into a serial device.

FILE is raw receiver bytes (a GPS driver recording, or a gpsd regression log); it is written byte for
byte. --to: a pyserial URL or device path that exists is opened and written; a path that does not exist
becomes a pty with a stable symlink at that path (printed on stdout), removed again at the end.
Pacing: before each line whose RMC/GGA time differs from the previous one, sleep that time difference
divided by R (--rate 10 plays ten times as fast; 0 writes as fast as the reader takes it). Jumps back in
time or of more than --max-gap-s seconds are not waited for.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import serial

from tools.pty_link import PtyLink

_TIMED = (b"RMC", b"GGA")


def line_time_s(line: bytes) -> float | None:
    """Seconds of day of an RMC/GGA line, else None."""
    start = line.find(b"$")
    if start < 0 or line[start + 3 : start + 6] not in _TIMED:
        return None
    fields = line[start:].split(b",")
    t = fields[1] if len(fields) > 1 else b""
    if len(t) < 6 or not t[:6].isdigit():
        return None
    try:
        return int(t[0:2]) * 3600 + int(t[2:4]) * 60 + float(t[4:])
    except ValueError:
        return None


def paced_lines(data: bytes, rate: float, max_gap_s: float) -> Iterator[tuple[float, bytes]]:
    """(seconds to wait before, line bytes including its end) for each line of ``data``."""
    last: float | None = None
    for line in data.splitlines(keepends=True):
        wait = 0.0
        t = line_time_s(line)
        if t is not None:
            if last is not None and rate > 0 and 0 < t - last <= max_gap_s:
                wait = (t - last) / rate
            last = t
        yield wait, line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pothole replay nmea", description=__doc__.splitlines()[0])
    p.add_argument("file", type=Path)
    p.add_argument("--to", required=True, help="pyserial URL or device path; a new path becomes a pty symlink")
    p.add_argument("--rate", type=float, default=1.0, help="speed-up of the NMEA time pacing (0: no pacing)")
    p.add_argument("--baud", type=int, default=115200, help="baud rate when --to is a real serial port")
    p.add_argument("--max-gap-s", type=float, default=5.0, help="longer time jumps in the file are not waited for")
    p.add_argument("--hold-s", type=float, default=0.0, help="wait this long before writing (a reader opens)")
    p.add_argument("--loop", type=int, default=1, help="play the file this many times")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    try:
        data = args.file.read_bytes()
    except OSError as exc:
        print(f"replay nmea: cannot read {args.file}: {exc}", file=sys.stderr)
        return 2
    link: PtyLink | None = None
    port: serial.SerialBase | None = None
    try:
        if "://" not in args.to and not Path(args.to).exists():
            link = PtyLink(args.to)
            print(str(link.link), flush=True)
            write = link.write
        else:
            port = serial.serial_for_url(args.to, baudrate=args.baud, timeout=1.0, write_timeout=5.0)
            write = port.write
        if args.hold_s > 0:
            time.sleep(args.hold_s)
        written = 0
        for _ in range(max(1, args.loop)):
            for wait, line in paced_lines(data, args.rate, args.max_gap_s):
                if wait > 0:
                    time.sleep(wait)
                write(line)
                written += len(line)
        if link is not None:
            time.sleep(0.2)  # let the reader take the tail before the pty goes away
        print(f"replay nmea: wrote {written} bytes from {args.file}", file=sys.stderr)
        return 0
    except (OSError, serial.SerialException, TimeoutError) as exc:
        print(f"replay nmea: writing to {args.to} failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        if port is not None:
            port.close()
        if link is not None:
            link.remove()
