"""Optional tiling of the road region: small potholes far ahead are a few pixels at 320 px.

The band of rows ``top..bottom`` (fractions of the frame height) is cut into ``tiles`` side-by-side crops
(overlapping by ``overlap`` of a tile's width); each crop runs through the network at its input size besides
the whole frame, and one NMS merges everything in frame pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from edge.detect.letterbox import preprocess
from edge.detect.onnx_detector import Detections, OnnxDetector


@dataclass(frozen=True)
class Tile:
    x0: int
    y0: int
    x1: int
    y1: int


def road_tiles(width: int, height: int, tiles: int, top: float, bottom: float, overlap: float = 0.2) -> list[Tile]:
    """``tiles`` crops spanning the frame width over rows top*H..bottom*H."""
    if tiles <= 0:
        return []
    if not 0.0 <= top < bottom <= 1.0:
        raise ValueError(f"road band must satisfy 0 <= top < bottom <= 1, got {top}, {bottom}")
    y0, y1 = round(top * height), round(bottom * height)
    tile_w = width / (tiles - (tiles - 1) * overlap) if tiles > 1 else float(width)
    step = tile_w * (1 - overlap)
    out = []
    for i in range(tiles):
        x0 = round(i * step)
        x1 = min(width, round(i * step + tile_w))
        out.append(Tile(x0, y0, x1, y1))
    return out


def detect_tiled(det: OnnxDetector, frame_bgr: np.ndarray, tiles: list[Tile]) -> Detections:
    """Whole frame plus every tile, merged by one NMS."""
    blob, lb = preprocess(frame_bgr, det.input_size)
    parts = [(*det.detect_input(blob), lb)]
    h, w = frame_bgr.shape[:2]
    for t in tiles:
        crop = frame_bgr[t.y0 : t.y1, t.x0 : t.x1]
        if crop.size == 0:
            continue
        blob, tlb = preprocess(np.ascontiguousarray(crop), det.input_size)
        mapped = replace(tlb, offset_x=float(t.x0), offset_y=float(t.y0), width=w, height=h)
        parts.append((*det.detect_input(blob), mapped))
    return det.finish(parts)
