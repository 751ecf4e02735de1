"""Detector cost per 1280x720 frame at the model's input size (the shipped model, onnxruntime on CPU).

Baseline: the letterbox + preprocess alone, run in the same process (the frame period at 30 FPS, 33.3 ms,
is given among the figures). Threads: onnxruntime's intra-op pool set to 2, the two cores of the target.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from edge.detect import OnnxDetector
from edge.detect.letterbox import preprocess
from edge.detect.model_path import shipped_model_path
from edge.detect.tiling import detect_tiled, road_tiles
from tools.bench.registry import BenchReport, measure, register

FRAME_PERIOD_MS = 1000.0 / 30.0
THREADS = 2


def _frame() -> np.ndarray:
    """A 1280x720 frame: a road-like photo when the training photos are at hand, else textured noise."""
    root = os.environ.get("POTHOLE_TEST_DATA", "")
    for base in (root, os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data")):
        if not base:
            continue
        folder = os.path.join(base, "pothole_images_odbl", "valid", "images")
        if os.path.isdir(folder):
            names = sorted(os.listdir(folder))
            if names:
                img = cv2.imread(os.path.join(folder, names[0]))
                if img is not None:
                    return cv2.resize(img, (1280, 720), interpolation=cv2.INTER_LINEAR)
    rng = np.random.default_rng(0)
    return cv2.GaussianBlur(rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8), (5, 5), 0)


def _detector() -> OnnxDetector:
    return OnnxDetector(shipped_model_path(), threads=THREADS)


@register("detector.frame_1280x720")
def bench_detect_frame() -> BenchReport:
    det = _detector()
    frame = _frame()
    full = measure(lambda: det.detect(frame), repeat=30, warmup=3)
    pre = measure(lambda: preprocess(frame, det.input_size), repeat=30, warmup=3)
    n = len(det.detect(frame))
    return BenchReport(
        name="detector.frame_1280x720",
        what=f"letterbox + model + decode + NMS of one 1280x720 frame at {det.input_size} px, {THREADS} threads",
        measured=full,
        baseline_name="letterbox + preprocess alone",
        baseline=pre,
        figures={
            "ms_per_frame_median": round(full.median * 1e3, 2),
            "ms_per_frame_p95": round(full.p95 * 1e3, 2),
            "preprocess_ms_median": round(pre.median * 1e3, 2),
            "frame_period_ms_30fps": round(FRAME_PERIOD_MS, 2),
            "fraction_of_frame_period": round(full.median * 1e3 / FRAME_PERIOD_MS, 3),
            "input_size": det.input_size,
            "model": det.name,
            "boxes_found": n,
        },
    )


@register("detector.tiled_3_road_tiles")
def bench_detect_tiled() -> BenchReport:
    det = _detector()
    frame = _frame()
    tiles = road_tiles(1280, 720, 3, 0.45, 0.75)
    tiled = measure(lambda: detect_tiled(det, frame, tiles), repeat=15, warmup=2)
    whole = measure(lambda: det.detect(frame), repeat=15, warmup=2)
    return BenchReport(
        name="detector.tiled_3_road_tiles",
        what="whole frame plus 3 road-band tiles (rows 45-75 %), one NMS",
        measured=tiled,
        baseline_name="whole frame only",
        baseline=whole,
        figures={"ms_tiled_median": round(tiled.median * 1e3, 2), "ms_whole_median": round(whole.median * 1e3, 2)},
    )
