"""The one camera-frame decoder: a CameraFrame's image as the BGR array (H, W, 3) uint8 it stands for.

Used by every consumer of camera frames (the detector, mono, fusion's evidence buffer), so a frame is good or bad
the same way everywhere. A ``jpeg`` frame's image is its JPEG bytes ((N,) uint8), decoded with OpenCV; a
``bgr8`` frame's image is the pixels themselves (returned as the message's read-only view, no copy). Either way
the result must be (H, W, 3) uint8 of the size the frame declares (``height`` x ``width``). A frame that is not
raises :class:`FrameDecodeError`, never returns something else.
"""

from __future__ import annotations

import cv2
import numpy as np

from edge.messages.base import MessageDecodeError
from edge.messages.sensors import CameraFrame


class FrameDecodeError(MessageDecodeError):
    """A CameraFrame whose image cannot be used; the message names the frame (source, seq) and what was wrong."""

    def __init__(self, frame: CameraFrame, reason: str) -> None:
        super().__init__(f"{frame.source} seq {frame.seq}: {reason}")
        self.source = frame.source
        self.seq = frame.seq
        self.reason = reason


def frame_image(frame: CameraFrame) -> np.ndarray:
    """The frame's BGR image (H, W, 3) uint8 of its declared size; :class:`FrameDecodeError` when it has none."""
    try:
        data = frame.image.to_numpy()
    except ValueError as exc:  # an Array built in-process, not validated by a decode
        raise FrameDecodeError(frame, f"image array is unusable: {exc}") from None
    if frame.encoding == "jpeg":
        if data.dtype != np.uint8 or data.size == 0:
            raise FrameDecodeError(frame, f"JPEG data must be non-empty uint8 bytes, got {data.dtype} {data.shape}")
        img = cv2.imdecode(np.ascontiguousarray(data).reshape(-1), cv2.IMREAD_COLOR)
        if img is None:
            raise FrameDecodeError(frame, "JPEG data does not decode")
    else:
        img = data
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise FrameDecodeError(frame, f"expected (H, W, 3) uint8, got {img.dtype} {img.shape}")
    if img.shape[:2] != (frame.height, frame.width):
        raise FrameDecodeError(
            frame, f"image is {img.shape[1]}x{img.shape[0]} but the frame says {frame.width}x{frame.height}"
        )
    return np.asarray(img)
