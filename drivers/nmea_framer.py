"""NMEA 0183 framing: a raw byte stream in, complete sentence lines out, and checksum verification.

The framer copes with what serial lines deliver: partial reads (a sentence split over any number of
``feed`` calls), NUL runs and binary garbage between sentences, CR/LF, LF-only or CR-only line ends, a
sentence cut short and run into the next one (``$GPGGA,0301$GPGLL,...*41``: the cut one is dropped, the
next one kept, as gpsd does), and over-long lines (dropped). Every byte it discards is counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# gpsd's NMEA_MAX: the NMEA standard says 82 characters, real receivers send longer, gpsd accepts 102.
MAX_SENTENCE_CHARS = 102
_STARTS = b"$!"
_ENDS = b"\r\n"
_HEX = frozenset(b"0123456789ABCDEFabcdef")


@dataclass
class FramerCounts:
    """What the framer saw: lines out, and what it threw away, by reason."""

    lines: int = 0
    nul_bytes: int = 0
    garbage_bytes: int = 0  # bytes outside any sentence that are not NUL, CR, LF or space
    truncated: int = 0  # a sentence interrupted by the start of the next one
    overlong: int = 0  # longer than max_chars without an end
    binary: int = 0  # a control or non-ASCII byte inside a sentence

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class NmeaFramer:
    """Feed bytes, get complete lines (``$...`` or ``!...`` without the line end) as ASCII text."""

    max_chars: int = MAX_SENTENCE_CHARS
    counts: FramerCounts = field(default_factory=FramerCounts)
    _buf: bytearray = field(default_factory=bytearray)
    _in_sentence: bool = False

    def feed(self, data: bytes) -> list[str]:
        out: list[str] = []
        for b in data:  # byte-wise: sentences are short, and every odd byte needs its own decision
            if not self._in_sentence:
                if b in _STARTS:
                    self._buf = bytearray((b,))
                    self._in_sentence = True
                elif b == 0:
                    self.counts.nul_bytes += 1
                elif b not in b"\r\n ":
                    self.counts.garbage_bytes += 1
                continue
            if b in _ENDS:
                self._emit(out)
            elif b in _STARTS:
                if _has_checksum_tail(self._buf):  # complete sentence with no line end at all
                    self._emit(out)
                else:
                    self.counts.truncated += 1
                self._buf = bytearray((b,))
                self._in_sentence = True
            elif b < 0x20 or b > 0x7E:
                self.counts.binary += 1
                if b == 0:
                    self.counts.nul_bytes += 1
                else:
                    self.counts.garbage_bytes += 1
                self._reset()
            elif len(self._buf) >= self.max_chars:
                self.counts.overlong += 1
                self._reset()
            else:
                self._buf.append(b)
        return out

    def pending(self) -> int:
        """Bytes of a sentence begun but not yet ended."""
        return len(self._buf) if self._in_sentence else 0

    def reset(self) -> None:
        """Forget a partial sentence (the device went away)."""
        if self._in_sentence and len(self._buf) > 1:
            self.counts.truncated += 1
        self._reset()

    def _emit(self, out: list[str]) -> None:
        if len(self._buf) > 1:
            out.append(self._buf.decode("ascii"))
            self.counts.lines += 1
        self._reset()

    def _reset(self) -> None:
        self._buf = bytearray()
        self._in_sentence = False


def _has_checksum_tail(buf: bytearray) -> bool:
    return len(buf) >= 4 and buf[-3] == 0x2A and buf[-2] in _HEX and buf[-1] in _HEX


class NmeaLineError(ValueError):
    """A framed line that is not an acceptable sentence; ``kind`` is the health counter it goes to."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def nmea_checksum(body: str) -> int:
    """XOR of the characters between the start character and '*'."""
    total = 0
    for ch in body.encode("ascii"):
        total ^= ch
    return total


def check_line(line: str, require_checksum: bool = True) -> str:
    """The line itself when its checksum is right (or absent and not required); else NmeaLineError.

    The sentence may start after leading spaces (one beidou-bd line does); those are stripped.
    """
    text = line.strip(" ")
    if len(text) < 6 or text[0] not in "$!":
        raise NmeaLineError("malformed", f"not an NMEA sentence: {line[:40]!r}")
    star = text.rfind("*")
    if star < 0:
        if require_checksum:
            raise NmeaLineError("missing_checksum", f"no checksum: {line[:40]!r}")
        return text
    given = text[star + 1 :]
    if len(given) != 2 or any(c not in "0123456789ABCDEFabcdef" for c in given):
        raise NmeaLineError("malformed", f"bad checksum field {given[:8]!r}: {line[:40]!r}")
    want = nmea_checksum(text[1:star])
    if int(given, 16) != want:
        raise NmeaLineError("bad_checksum", f"checksum {given} != {want:02X}: {line[:40]!r}")
    return text
