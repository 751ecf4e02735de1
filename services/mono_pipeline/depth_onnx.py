"""The ``onnx`` depth source: a MiDaS / Depth-Anything-style relative-depth model given by path.

The model reads one image [1, 3, H, W] float32 RGB in [0, 1] (H, W from its input shape, the frame resized to
them) and writes [1, H', W'] or [1, 1, H', W'] relative depth; ``output="disparity"`` (MiDaS, Depth Anything:
larger = nearer) is negated so that larger means deeper. The output is resized to the frame once per frame and
each ROI is cut from it unchanged (depth kind "relative").
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from services.mono_pipeline.depth_source import Box, DepthError, DepthKind, DepthPatch, FramePair


class OnnxDepth:
    kind: DepthKind = "relative"
    needs_earlier = False

    def __init__(self, path: str | Path, output: str = "disparity", threads: int = 1) -> None:
        import onnxruntime as ort

        p = Path(path)
        if not p.is_file():
            raise DepthError(f"depth model {p} does not exist")
        so = ort.SessionOptions()
        if threads > 0:
            so.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(p), so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own types for a bad file
            raise DepthError(f"depth model {p} cannot be loaded: {exc}") from None
        inp = self.session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or not all(isinstance(d, int) for d in shape[2:]):
            raise DepthError(f"depth model {p}: input {inp.name} must be [1, 3, H, W] with fixed H, W, is {shape}")
        self.input_name = inp.name
        self.size = (int(shape[3]), int(shape[2]))  # W, H
        self.sign = -1.0 if output == "disparity" else 1.0
        self._cache: tuple[int, np.ndarray] | None = None

    def frame_depth(self, pair: FramePair) -> np.ndarray:
        """The model's output for the frame, at the frame's size, larger = deeper (cached per frame)."""
        if self._cache is not None and self._cache[0] == pair.current_stamp_ns:
            return self._cache[1]
        bgr = pair.bgr if pair.bgr is not None else cv2.cvtColor(pair.current, cv2.COLOR_GRAY2BGR)
        h, w = bgr.shape[:2]
        img = bgr if (w, h) == self.size else cv2.resize(bgr, self.size, interpolation=cv2.INTER_AREA)
        x = img[:, :, ::-1].astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        out = np.asarray(self.session.run(None, {self.input_name: np.ascontiguousarray(x)})[0], dtype=np.float32)
        out = out.reshape(out.shape[-2], out.shape[-1])
        if out.shape != (h, w):
            out = np.asarray(cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR), dtype=np.float32)
        d = self.sign * out
        self._cache = (pair.current_stamp_ns, d)
        return d

    def patch(self, pair: FramePair, box: Box) -> DepthPatch:
        d = self.frame_depth(pair)
        x0, y0, x1, y1 = box
        crop = np.ascontiguousarray(d[y0:y1, x0:x1])
        if crop.size == 0:
            raise DepthError(f"ROI {box} is outside the frame")
        return DepthPatch(
            depth=crop, valid=np.isfinite(crop), box=box, scale=1.0, inner=(0, 0, x1 - x0, y1 - y0), kind="relative"
        )
