"""`pothole replay pcap FILE [--to HOST] [--rate R] [--data-port P] [--position-port P]`.

Sends a capture's UDP payloads (data and position packets) to HOST (127.0.0.1 by default, never the capture's
own addresses) at the recorded pace times R. Reads classic pcap and pcapng (dpkt), Ethernet, Linux cooked
(SLL) or raw-IP link types. A datagram to port 2368 is a data packet and one to 8308 a position packet; to any
other port (a capture the driver recorded on test ports) a 512-byte payload is a position packet and anything
else a data packet. --rate 0 sends as fast as the socket takes them.
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import dpkt

log = logging.getLogger("tools.replay_pcap")

DATA_PORT = 2368
POSITION_PORT = 8308
POSITION_BYTES = 512


@dataclass(frozen=True)
class Datagram:
    ts: float  # capture time, seconds
    payload: bytes
    position: bool


def _reader(fh: BinaryIO) -> dpkt.pcap.Reader | dpkt.pcapng.Reader:
    magic = fh.read(4)
    fh.seek(0)
    if magic == b"\x0a\x0d\x0d\x0a":
        return dpkt.pcapng.Reader(fh)
    return dpkt.pcap.Reader(fh)


def _udp_of(buf: bytes, linktype: int) -> dpkt.udp.UDP | None:
    try:
        if linktype == dpkt.pcap.DLT_EN10MB:
            ip = dpkt.ethernet.Ethernet(buf).data
        elif linktype == dpkt.pcap.DLT_LINUX_SLL:
            ip = dpkt.sll.SLL(buf).data
        elif linktype in (dpkt.pcap.DLT_RAW, 101, 228):
            ip = dpkt.ip.IP(buf)
        else:
            return None
    except (dpkt.UnpackError, ValueError):
        return None
    if isinstance(ip, dpkt.ip.IP) and isinstance(ip.data, dpkt.udp.UDP):
        return ip.data
    return None


def read_datagrams(path: Path) -> Iterator[Datagram]:
    """The capture's UDP datagrams in file order, classified as data or position packets."""
    with open(path, "rb") as fh:
        reader = _reader(fh)
        linktype = reader.datalink()
        for ts, buf in reader:
            udp = _udp_of(bytes(buf), linktype)
            if udp is None:
                continue
            payload = bytes(udp.data)
            if udp.dport in (DATA_PORT, POSITION_PORT):
                position = udp.dport == POSITION_PORT
            else:
                position = len(payload) == POSITION_BYTES
            yield Datagram(float(ts), payload, position)


def replay(
    datagrams: list[Datagram], host: str, data_port: int, position_port: int, rate: float
) -> tuple[int, int, float]:
    """Send ``datagrams`` at the recorded pace times ``rate``; (data sent, position sent, seconds taken)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
    n_data = n_pos = 0
    t0 = time.perf_counter()
    ts0 = datagrams[0].ts if datagrams else 0.0
    try:
        for d in datagrams:
            if rate > 0:
                due = t0 + (d.ts - ts0) / rate
                wait = due - time.perf_counter()
                if wait > 0.0005:
                    time.sleep(wait)
            dest = (host, position_port if d.position else data_port)
            while True:
                try:
                    sock.sendto(d.payload, dest)
                    break
                except BlockingIOError:
                    time.sleep(0.0005)
            if d.position:
                n_pos += 1
            else:
                n_data += 1
    finally:
        sock.close()
    return n_data, n_pos, time.perf_counter() - t0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="pothole replay pcap", description=__doc__.split("\n\n")[1])
    p.add_argument("file", type=Path, help="a pcap or pcapng capture")
    p.add_argument("--to", default="127.0.0.1", help="destination host (default 127.0.0.1)")
    p.add_argument("--rate", type=float, default=1.0, help="pace multiplier (2 = twice real time, 0 = flat out)")
    p.add_argument("--data-port", type=int, default=DATA_PORT)
    p.add_argument("--position-port", type=int, default=POSITION_PORT)
    args = p.parse_args(argv)
    if not args.file.is_file():
        print(f"pothole replay pcap: no such file: {args.file}", file=sys.stderr)
        return 2
    if args.rate < 0:
        print("pothole replay pcap: --rate must be >= 0", file=sys.stderr)
        return 2
    try:
        datagrams = list(read_datagrams(args.file))
    except (ValueError, dpkt.UnpackError, OSError) as exc:
        print(f"pothole replay pcap: cannot read {args.file}: {exc}", file=sys.stderr)
        return 2
    n_data, n_pos, took = replay(datagrams, args.to, args.data_port, args.position_port, args.rate)
    print(
        f"replayed {args.file.name}: {n_data} data + {n_pos} position packets to {args.to} "
        f"ports {args.data_port}/{args.position_port} in {took:.3f} s",
        file=sys.stderr,
    )
    return 0
