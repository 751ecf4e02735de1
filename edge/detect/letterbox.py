"""Letterbox preprocessing: keep the aspect ratio, pad to a square, and map boxes back to the frame.

The padding is centred (as in the YOLO tools) with grey 114; the network input is NCHW float32 RGB in 0..1.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

PAD_VALUE = 114


@dataclass(frozen=True)
class Letterbox:
    """How a frame was placed on the network input: input = (frame - offset) * scale + (pad_x, pad_y)."""

    scale: float
    pad_x: int
    pad_y: int
    width: int  # the frame's size
    height: int
    offset_x: float = 0.0  # where the letterboxed image (a tile) starts in the frame
    offset_y: float = 0.0

    def to_frame(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        """Network-input pixel boxes (K, 4) -> frame pixel boxes, clipped to the frame."""
        out = np.empty_like(boxes_xyxy, dtype=np.float32)
        out[:, [0, 2]] = (boxes_xyxy[:, [0, 2]] - self.pad_x) / self.scale + self.offset_x
        out[:, [1, 3]] = (boxes_xyxy[:, [1, 3]] - self.pad_y) / self.scale + self.offset_y
        out[:, [0, 2]] = out[:, [0, 2]].clip(0, self.width)
        out[:, [1, 3]] = out[:, [1, 3]].clip(0, self.height)
        return out


def letterbox(image_bgr: np.ndarray, size: int) -> tuple[np.ndarray, Letterbox]:
    """BGR uint8 (H, W, 3) -> (size x size BGR uint8 padded image, the mapping)."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ValueError(f"expected a BGR uint8 image (H, W, 3), got {image_bgr.dtype} {image_bgr.shape}")
    h, w = image_bgr.shape[:2]
    if h == 0 or w == 0:
        raise ValueError(f"empty image {image_bgr.shape}")
    r = min(size / w, size / h)
    nw, nh = max(1, round(w * r)), max(1, round(h * r))
    dx, dy = (size - nw) // 2, (size - nh) // 2
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR
        resized = cv2.resize(image_bgr, (nw, nh), interpolation=interp)
    else:
        resized = image_bgr
    padded = cv2.copyMakeBorder(
        resized, dy, size - nh - dy, dx, size - nw - dx, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3
    )
    return padded, Letterbox(scale=r, pad_x=dx, pad_y=dy, width=w, height=h)


def to_blob(padded_bgr: np.ndarray) -> np.ndarray:
    """(S, S, 3) BGR uint8 -> (1, 3, S, S) float32 RGB in 0..1."""
    blob: np.ndarray = cv2.dnn.blobFromImage(padded_bgr, scalefactor=1.0 / 255.0, swapRB=True)
    return blob


def preprocess(image_bgr: np.ndarray, size: int) -> tuple[np.ndarray, Letterbox]:
    padded, lb = letterbox(image_bgr, size)
    return to_blob(padded), lb
