"""Velodyne UDP payloads into a classic pcap (Ethernet/IPv4/UDP, the sensor's broadcast addresses)."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import BinaryIO

import dpkt

SENSOR_IP = "192.168.1.201"
BROADCAST_IP = "255.255.255.255"
SENSOR_MAC = bytes.fromhex("607688000001")
BROADCAST_MAC = b"\xff" * 6


def frame(payload: bytes, port: int) -> bytes:
    udp = dpkt.udp.UDP(sport=port, dport=port, data=payload)
    udp.ulen = len(udp)
    ip = dpkt.ip.IP(
        src=socket.inet_aton(SENSOR_IP),
        dst=socket.inet_aton(BROADCAST_IP),
        p=dpkt.ip.IP_PROTO_UDP,
        ttl=64,
        id=0,
        data=udp,
    )
    ip.len = len(ip)
    eth = dpkt.ethernet.Ethernet(dst=BROADCAST_MAC, src=SENSOR_MAC, type=dpkt.ethernet.ETH_TYPE_IP, data=ip)
    return bytes(eth)


class PcapWriter:
    def __init__(self, path: Path) -> None:
        self._f: BinaryIO = path.open("wb")
        self._w = dpkt.pcap.Writer(self._f, snaplen=65535, linktype=dpkt.pcap.DLT_EN10MB)

    def write(self, ts_s: float, payload: bytes, port: int) -> None:
        self._w.writepkt(frame(payload, port), ts=round(ts_s, 6))

    def close(self) -> None:
        self._w.close()


def read_udp(path: str | Path) -> list[tuple[float, int, bytes]]:
    """(ts, destination port, payload) of every UDP packet in a pcap."""
    out = []
    with Path(path).open("rb") as f:
        for ts, buf in dpkt.pcap.Reader(f):
            eth = dpkt.ethernet.Ethernet(buf)
            ip = eth.data
            if isinstance(ip, dpkt.ip.IP) and isinstance(ip.data, dpkt.udp.UDP):
                out.append((float(ts), int(ip.data.dport), bytes(ip.data.data)))
    return out
