"""Raw-input recording as classic pcap (Ethernet/IPv4/UDP), written by a thread, rotated by size.

The live path only calls :meth:`PcapRecorder.offer`, which never blocks: a packet that does not fit the bounded
queue is dropped and counted. The writer thread frames each payload as the UDP datagram it arrived as (source
address and port as received, destination the driver's address and port), rotates to a new file before one
would pass ``max_bytes`` and deletes the oldest files beyond ``max_files``. Files are
``<prefix>-<UTC yyyymmddTHHMMSS>-<n>.pcap``; a file being written ends in ``.pcap.part`` until it is closed.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from pathlib import Path
from typing import BinaryIO

import dpkt

from edge.config.schema import Record

log = logging.getLogger("drivers.pcap_record")

_STOP = object()
PCAP_HEADER_BYTES = 24
RECORD_OVERHEAD_BYTES = 16 + 14 + 20 + 8  # pcap record header + Ethernet + IPv4 + UDP


def udp_frame(payload: bytes, src: tuple[str, int], dst: tuple[str, int]) -> bytes:
    """An Ethernet frame holding ``payload`` as a UDP datagram from ``src`` to ``dst``."""
    udp = dpkt.udp.UDP(sport=src[1], dport=dst[1], data=payload)
    udp.ulen = len(udp)
    ip = dpkt.ip.IP(src=socket.inet_aton(src[0]), dst=socket.inet_aton(dst[0]), p=dpkt.ip.IP_PROTO_UDP, ttl=64)
    ip.data = udp
    ip.len = len(ip)
    eth = dpkt.ethernet.Ethernet(src=b"\x60\x76\x88\x00\x00\x00", dst=b"\xff" * 6, type=dpkt.ethernet.ETH_TYPE_IP)
    eth.data = ip
    return bytes(eth)


class PcapRecorder:
    """A bounded queue and a writer thread that records datagrams into rotating pcap files."""

    def __init__(self, rec: Record, prefix: str, queue_packets: int = 16384) -> None:
        self.dir = Path(rec.dir)
        self.max_bytes = max(rec.max_bytes, 4096)
        self.max_files = max(rec.max_files, 1)
        self.prefix = prefix
        self.dropped = 0
        self.written = 0
        self.errors = 0
        self.last_error = ""
        self.files: list[Path] = []
        self._q: queue.Queue[object] = queue.Queue(maxsize=queue_packets)
        self._fh: BinaryIO | None = None
        self._writer: dpkt.pcap.Writer | None = None
        self._part: Path | None = None
        self._size = 0
        self._n = 0
        self.dir.mkdir(parents=True, exist_ok=True)
        self._thread = threading.Thread(target=self._run, name="pcap-record", daemon=True)
        self._thread.start()

    def offer(self, wall_s: float, payload: bytes, src: tuple[str, int], dst: tuple[str, int]) -> None:
        """Queue one datagram for the file; never blocks (a full queue drops and counts)."""
        try:
            self._q.put_nowait((wall_s, payload, src, dst))
        except queue.Full:
            self.dropped += 1

    def close(self, timeout: float = 2.0) -> None:
        """Write what is queued, close the file and stop the thread."""
        deadline = time.monotonic() + timeout
        while self._thread.is_alive() and time.monotonic() < deadline:
            try:
                self._q.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                continue
        self._thread.join(max(0.0, deadline - time.monotonic()))

    def _open(self) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        self._n += 1
        self._part = self.dir / f"{self.prefix}-{stamp}-{self._n:04d}.pcap.part"
        self._fh = open(self._part, "wb")  # noqa: SIM115
        self._writer = dpkt.pcap.Writer(self._fh, snaplen=65535, linktype=dpkt.pcap.DLT_EN10MB)
        self._size = PCAP_HEADER_BYTES

    def _finish_file(self) -> None:
        if self._fh is None or self._part is None:
            return
        self._fh.close()
        final = self._part.with_suffix("")  # drop ".part"
        self._part.rename(final)
        self.files.append(final)
        self._fh = self._writer = self._part = None
        while len(self.files) > self.max_files:
            old = self.files.pop(0)
            old.unlink(missing_ok=True)
            log.info("recording rotated out file=%s", old)

    def _write(self, wall_s: float, payload: bytes, src: tuple[str, int], dst: tuple[str, int]) -> None:
        frame = udp_frame(payload, src, dst)
        need = 16 + len(frame)
        if self._fh is not None and self._size + need > self.max_bytes:
            self._finish_file()
        if self._fh is None:
            self._open()
        assert self._writer is not None
        self._writer.writepkt(frame, ts=wall_s)
        self._size += need
        self.written += 1

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is _STOP:
                break
            try:
                self._write(*item)  # type: ignore[misc]
            except (OSError, ValueError) as exc:
                self.errors += 1
                self.last_error = str(exc)
                log.error("recording write failed dir=%s error=%s", self.dir, exc)
                self._fh = self._writer = None
        try:
            self._finish_file()
        except OSError as exc:
            log.error("recording close failed dir=%s error=%s", self.dir, exc)
