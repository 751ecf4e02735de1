"""The onnxruntime detector on tiny ONNX models with known outputs: layouts, letterbox mapping, threshold, NMS."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from detector_onnx import constant_model, yolov5_output, yolov8_output
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.detect import ModelError, OnnxDetector
from edge.detect.letterbox import letterbox, preprocess
from edge.detect.nms import batched_nms, nms
from edge.detect.onnx_detector import resolve_layout
from edge.detect.tiling import detect_tiled, road_tiles

# A 640 x 480 frame letterboxed to 320: scale 0.5, 40 px of padding above and below.
FRAME = np.full((480, 640, 3), 80, np.uint8)


def to_input(x1: float, y1: float, x2: float, y2: float) -> tuple[float, float, float, float]:
    """Frame xyxy -> network-input cx, cy, w, h for the 640x480 -> 320 letterbox."""
    return ((x1 + x2) / 4, (y1 + y2) / 4 + 40, (x2 - x1) / 2, (y2 - y1) / 2)


def test_yolov8_layout_boxes_come_back_in_frame_pixels(tmp_path: Path) -> None:
    a = to_input(100, 100, 200, 180)
    b = to_input(400, 300, 600, 460)
    rows = [
        (*a, 0.9, 0.0),
        (*[v + 1 for v in a], 0.8, 0.0),  # near-duplicate of a, same class: suppressed by NMS
        (*a, 0.0, 0.7),  # same place, other class: kept
        (*b, 0.6, 0.1),
        (*to_input(10, 10, 50, 50), 0.2, 0.1),  # below the 0.25 threshold
    ]
    path = constant_model(tmp_path / "v8.onnx", yolov8_output(rows, nc=2))
    det = OnnxDetector(path, confidence=0.25, iou=0.45)
    d = det.detect(FRAME)
    assert len(d) == 3
    np.testing.assert_allclose(d.scores, [0.9, 0.7, 0.6], atol=1e-6)
    np.testing.assert_array_equal(d.classes, [0, 1, 0])
    np.testing.assert_allclose(d.boxes[0], [100, 100, 200, 180], atol=1e-3)
    np.testing.assert_allclose(d.boxes[1], [100, 100, 200, 180], atol=1e-3)
    np.testing.assert_allclose(d.boxes[2], [400, 300, 600, 460], atol=1e-3)


def test_yolov5_layout_multiplies_objectness_and_class(tmp_path: Path) -> None:
    a = to_input(300, 200, 340, 260)
    rows = [
        (*a, 0.9, 0.5, 1.0),  # class 1 at 0.9
        (*to_input(0, 0, 30, 30), 0.5, 0.4, 0.1),  # 0.2 < 0.25
        (*to_input(500, 100, 630, 200), 0.8, 0.5, 0.1),  # class 0 at 0.4
    ]
    path = constant_model(tmp_path / "v5.onnx", yolov5_output(rows, nc=2))
    d = OnnxDetector(path, confidence=0.25).detect(FRAME)
    assert len(d) == 2
    np.testing.assert_allclose(d.scores, [0.9, 0.4], atol=1e-6)
    np.testing.assert_array_equal(d.classes, [1, 0])
    np.testing.assert_allclose(d.boxes, [[300, 200, 340, 260], [500, 100, 630, 200]], atol=1e-3)


def test_forced_layout_and_ambiguous_shapes() -> None:
    assert resolve_layout((1, 5, 2100), "auto") == "yolov8"
    assert resolve_layout((1, 2100, 6), "auto") == "yolov5"
    assert resolve_layout((1, 6, 6), "yolov5") == "yolov5"
    with pytest.raises(ModelError, match="layout"):
        resolve_layout((1, 6, 6), "auto")
    with pytest.raises(ModelError, match=r"\[1, A, B\]"):
        resolve_layout((2100, 5), "auto")


def test_boxes_are_clipped_to_the_frame(tmp_path: Path) -> None:
    rows = [(160.0, 160.0, 400.0, 400.0, 0.9)]  # bigger than the input
    d = OnnxDetector(constant_model(tmp_path / "m.onnx", yolov8_output(rows, nc=1))).detect(FRAME)
    np.testing.assert_allclose(d.boxes[0], [0, 0, 640, 480], atol=1e-3)


def test_missing_or_bad_model_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        OnnxDetector(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="cannot load"):
        OnnxDetector(bad)


def test_fixed_model_input_size_wins_over_the_configured_one(tmp_path: Path) -> None:
    rows = [(128.0, 128.0, 64.0, 64.0, 0.9)]
    det = OnnxDetector(constant_model(tmp_path / "m.onnx", yolov8_output(rows, nc=1), size=256), input_size=320)
    assert det.input_size == 256
    d = det.detect(np.zeros((256, 256, 3), np.uint8))
    np.testing.assert_allclose(d.boxes[0], [96, 96, 160, 160], atol=1e-3)


def test_letterbox_blob_is_rgb_in_unit_range() -> None:
    img = np.zeros((100, 200, 3), np.uint8)
    img[:, :, 0] = 255  # blue
    blob, lb = preprocess(img, 320)
    assert blob.shape == (1, 3, 320, 320) and blob.dtype == np.float32
    assert (lb.scale, lb.pad_x, lb.pad_y) == (1.6, 0, 80)
    assert blob[0, 2, 160, 160] == pytest.approx(1.0) and blob[0, 0, 160, 160] == 0.0
    assert blob[0, 0, 10, 10] == pytest.approx(114 / 255)


@settings(max_examples=60, deadline=None)
@given(
    w=st.integers(20, 2000),
    h=st.integers(20, 2000),
    fx=st.floats(0, 0.9),
    fy=st.floats(0, 0.9),
    fw=st.floats(0.05, 0.1),
    fh=st.floats(0.05, 0.1),
)
def test_letterbox_mapping_round_trips(w: int, h: int, fx: float, fy: float, fw: float, fh: float) -> None:
    _, lb = letterbox(np.zeros((h, w, 3), np.uint8), 320)
    frame_box = np.array([[fx * w, fy * h, (fx + fw) * w, (fy + fh) * h]], np.float32)
    inp = frame_box.copy()
    inp[:, [0, 2]] = inp[:, [0, 2]] * lb.scale + lb.pad_x
    inp[:, [1, 3]] = inp[:, [1, 3]] * lb.scale + lb.pad_y
    np.testing.assert_allclose(lb.to_frame(inp), frame_box, rtol=1e-4, atol=1e-2)


def test_nms_keeps_the_best_of_overlapping_boxes() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10]], np.float32)
    scores = np.array([0.5, 0.9, 0.4, 0.3], np.float32)
    assert nms(boxes, scores, 0.5).tolist() == [1, 2]
    assert batched_nms(boxes, scores, np.array([0, 0, 0, 1]), 0.5).tolist() == [1, 2, 3]
    assert batched_nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0), 0.5).tolist() == []


def test_road_tiles_cover_the_band_with_overlap() -> None:
    tiles = road_tiles(1280, 720, 3, 0.45, 0.75, overlap=0.2)
    assert len(tiles) == 3
    assert tiles[0].x0 == 0 and tiles[-1].x1 == 1280
    assert all(t.y0 == 324 and t.y1 == 540 for t in tiles)
    assert all(a.x1 > b.x0 for a, b in itertools.pairwise(tiles))
    assert road_tiles(1280, 720, 0, 0.4, 0.8) == []
    with pytest.raises(ValueError, match="road band"):
        road_tiles(1280, 720, 2, 0.8, 0.4)


def test_tiled_detection_maps_each_tile_box_to_its_place_in_the_frame(tmp_path: Path) -> None:
    # the constant model finds a 32 px box at the input centre, whatever it is shown
    rows = [(160.0, 160.0, 32.0, 32.0, 0.9)]
    det = OnnxDetector(constant_model(tmp_path / "m.onnx", yolov8_output(rows, nc=1)), iou=0.3)
    frame = np.zeros((720, 1280, 3), np.uint8)
    tiles = road_tiles(1280, 720, 2, 0.5, 1.0, overlap=0.0)  # two 640 x 360 tiles: scale 0.5, pad_y 70
    d = detect_tiled(det, frame, tiles)
    got = sorted(map(tuple, np.round(d.boxes, 2).tolist()))
    # whole frame: scale 0.25, pad_y 70 -> centre (640, 360), 128 px; tiles: centre (320|960, 540), 64 px
    assert got == sorted([(576.0, 296.0, 704.0, 424.0), (288.0, 508.0, 352.0, 572.0), (928.0, 508.0, 992.0, 572.0)])
