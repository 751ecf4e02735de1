"""An onnxruntime detector for YOLO-family exports.

Two output layouts are decoded:
- YOLOv8/v11 style ``[1, 4 + nc, N]``: cx, cy, w, h (network-input pixels), then nc class scores;
- YOLOv5/v7 style ``[1, N, 5 + nc]``: cx, cy, w, h, objectness, then nc class scores (score = obj * cls).
``layout="auto"`` tells them apart by shape: the candidate axis N is the longer one. The input is the first
graph input, NCHW float32 RGB in 0..1, letterboxed to the model's square input size.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import onnxruntime as ort

from edge.detect.letterbox import Letterbox, preprocess
from edge.detect.nms import batched_nms

log = logging.getLogger("edge.detect")

Layout = Literal["auto", "yolov8", "yolov5"]


class ModelError(ValueError):
    """A model that cannot be loaded or whose output is not a supported YOLO layout."""


@dataclass(frozen=True)
class Detections:
    """Boxes in frame pixels: boxes (K, 4) float32 x1 y1 x2 y2, scores (K,) float32, classes (K,) int32."""

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32))

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


def resolve_layout(shape: tuple[int, ...], layout: Layout) -> Literal["yolov8", "yolov5"]:
    """Which layout an output of ``shape`` (batch dimension included) has."""
    if len(shape) != 3 or shape[0] != 1:
        raise ModelError(f"expected a [1, A, B] detection output, got shape {list(shape)}")
    if layout != "auto":
        need = 5 if layout == "yolov8" else 6
        attrs = shape[1] if layout == "yolov8" else shape[2]
        if attrs < need:
            raise ModelError(f"output {list(shape)} is too narrow for the {layout} layout")
        return layout
    a, b = shape[1], shape[2]
    if a < b and a >= 5:
        return "yolov8"
    if b < a and b >= 6:
        return "yolov5"
    raise ModelError(f"cannot tell the layout of output {list(shape)}: set detector.layout")


def decode(output: np.ndarray, layout: Layout, confidence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw output -> (xyxy boxes in network-input pixels, scores, classes) above ``confidence``."""
    kind = resolve_layout(tuple(int(d) for d in output.shape), layout)
    rows = output[0].T if kind == "yolov8" else output[0]
    rows = rows.astype(np.float32, copy=False)
    if kind == "yolov8":
        cls_scores = rows[:, 4:]
    else:
        cls_scores = rows[:, 5:] * rows[:, 4:5]
    classes = np.argmax(cls_scores, axis=1)
    scores = cls_scores[np.arange(rows.shape[0]), classes]
    keep = scores >= confidence
    r = rows[keep]
    cx, cy, w, h = r[:, 0], r[:, 1], r[:, 2], r[:, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float32)
    return boxes, scores[keep].astype(np.float32), classes[keep].astype(np.int32)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class OnnxDetector:
    """Load once, then ``detect(frame_bgr)`` per frame."""

    def __init__(
        self,
        model: str | Path,
        *,
        input_size: int = 320,
        confidence: float = 0.25,
        iou: float = 0.45,
        layout: Layout = "auto",
        max_det: int = 300,
        threads: int = 0,
    ) -> None:
        path = Path(model)
        if not path.is_file():
            raise ModelError(f"detector model not found: {path}")
        opts = ort.SessionOptions()
        if threads > 0:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises several private exception types
            raise ModelError(f"cannot load detector model {path}: {exc}") from exc
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        shape = list(inp.shape)
        if len(shape) != 4:
            raise ModelError(f"{path}: expected an NCHW image input, got shape {shape}")
        static = [d for d in shape[2:] if isinstance(d, int)]
        if len(static) == 2:
            if static[0] != static[1]:
                raise ModelError(f"{path}: only square inputs are supported, got {shape}")
            if static[0] != input_size:
                log.info(
                    "model %s has a fixed input of %d px (configured %d): using %d",
                    path.name,
                    static[0],
                    input_size,
                    static[0],
                )
            input_size = static[0]
        self.path = path
        self.sha256 = file_sha256(path)
        self.input_size = input_size
        self.confidence = confidence
        self.iou = iou
        self.layout: Layout = layout
        self.max_det = max_det
        self.name = f"{path.name}@{self.sha256[:12]}"

    def raw(self, blob: np.ndarray) -> np.ndarray:
        out = self.session.run(None, {self.input_name: blob})[0]
        return np.asarray(out)

    def detect_input(self, blob: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decoded candidates of one preprocessed input, in network-input pixels, before NMS."""
        return decode(self.raw(blob), self.layout, self.confidence)

    def detect(self, frame_bgr: np.ndarray) -> Detections:
        blob, lb = preprocess(frame_bgr, self.input_size)
        boxes, scores, classes = self.detect_input(blob)
        return self.finish([(boxes, scores, classes, lb)])

    def finish(self, parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, Letterbox]]) -> Detections:
        """Map candidates of one or more inputs (tiles) to the frame, then one NMS over all of them."""
        mapped = [(lb.to_frame(b), s, c) for b, s, c, lb in parts if b.shape[0]]
        if not mapped:
            return Detections.empty()
        boxes = np.concatenate([m[0] for m in mapped])
        scores = np.concatenate([m[1] for m in mapped])
        classes = np.concatenate([m[2] for m in mapped])
        ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        boxes, scores, classes = boxes[ok], scores[ok], classes[ok]
        keep = batched_nms(boxes, scores, classes, self.iou, self.max_det)
        return Detections(boxes[keep], scores[keep], classes[keep])
