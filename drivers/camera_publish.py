"""CameraFrames onto the bus with no copy or allocation per frame beyond the one the transport needs.

``make_frame`` (drivers/camera.py) puts a view of the decoded pixels in the message (no ``tobytes``);
:class:`FramePublisher` encodes it into one buffer reused from frame to frame (msgspec ``encode_into``: the
buffer's pages are not faulted in again for every 2.7 MB frame) and hands that buffer to the bus's payload:
with ``[bus] shared_memory`` on, one copy into the shared-memory pool and peers on this computer map it; off, Zenoh
copies it for the network transport. The publisher is latest-wins (CongestionControl.DROP, as
``Bus.publisher(latest=True)``): a congested peer loses frames, the driver never waits for one.
"""

from __future__ import annotations

from typing import cast

import msgspec
import zenoh

from edge.bus import Bus
from edge.messages import CameraFrame


class FramePublisher:
    """A latest-wins publisher of CameraFrames on ``keyexpr``, reusing one encode buffer."""

    def __init__(self, bus: Bus, keyexpr: str) -> None:
        self.keyexpr = keyexpr
        self._bus = bus
        self._pub = bus.session.declare_publisher(
            keyexpr,
            congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE,
            priority=zenoh.Priority.DATA,
        )
        self._encoder = msgspec.msgpack.Encoder()
        self._buf = bytearray()
        self.sent = 0
        self.bytes = 0

    def put(self, frame: CameraFrame) -> int:
        """Publish one frame (never blocks on a slow peer); the bytes it took on the wire."""
        self._encoder.encode_into(frame, self._buf)
        self._pub.put(self._bus.payload(cast("bytes", self._buf)))  # payload takes any bytes-like buffer
        self.sent += 1
        self.bytes += len(self._buf)
        return len(self._buf)

    def close(self) -> None:
        self._pub.undeclare()
