"""Bytes from the receiver to merged epochs: framing, checksum, pynmea2 parsing, epoch merging.

Every line that is not accepted is counted by reason (``rejected``) with the last reason's text, so the
driver can put them in its health; nothing here raises on bad input.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pynmea2

from drivers.nmea_epoch import Epoch, EpochMerger
from drivers.nmea_framer import NmeaFramer, NmeaLineError, check_line


@dataclass
class NmeaStream:
    require_checksum: bool = True
    framer: NmeaFramer = field(default_factory=NmeaFramer)
    merger: EpochMerger = field(default_factory=EpochMerger)
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    last_error: str = ""

    def feed(self, data: bytes, recv_mono_ns: int = 0, recv_wall_ns: int = 0) -> list[Epoch]:
        out: list[Epoch] = []
        for line in self.framer.feed(data):
            try:
                text = check_line(line, self.require_checksum)
                msg = pynmea2.parse(text, check=False)
            except NmeaLineError as exc:
                self._reject(exc.kind, str(exc))
                continue
            except pynmea2.SentenceTypeError:
                self.accepted += 1  # a valid sentence of a type we have no use for
                continue
            except (pynmea2.ParseError, ValueError) as exc:
                self._reject("parse", f"{exc}: {line[:40]!r}")
                continue
            self.accepted += 1
            out.extend(self.merger.push(msg, recv_mono_ns, recv_wall_ns))
        return out

    def flush(self) -> Epoch | None:
        return self.merger.flush()

    def reset_line(self) -> None:
        """The device went away: drop the partial sentence (the epoch state stays)."""
        self.framer.reset()

    def _reject(self, kind: str, message: str) -> None:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        self.last_error = message

    def discarded(self) -> dict[str, int]:
        """Everything thrown away so far, lines and bytes, by reason."""
        c = self.framer.counts
        out = dict(self.rejected)
        for name in ("truncated", "overlong", "binary"):
            if getattr(c, name):
                out[name] = getattr(c, name)
        if c.garbage_bytes:
            out["garbage_bytes"] = c.garbage_bytes
        if c.nul_bytes:
            out["nul_bytes"] = c.nul_bytes
        return out
