"""Tiny ONNX models built with onnx.helper for the detector tests: known boxes in YOLOv8 or YOLOv5 layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402


def constant_model(path: Path, output: np.ndarray, size: int = 320) -> Path:
    """A graph that reads 'images' [1, 3, size, size] and emits ``output`` (+ 0 * mean(images)), float32."""
    out = output.astype(np.float32)
    const = numpy_helper.from_array(out, "boxes_const")
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Constant", [], ["shape3"], value=numpy_helper.from_array(np.array([1, 1, 1], np.int64))),
        helper.make_node("Reshape", ["m", "shape3"], ["m3"]),
        helper.make_node("Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0.0, np.float32))),
        helper.make_node("Mul", ["m3", "zero"], ["z"]),
        helper.make_node("Constant", [], ["c"], value=const),
        helper.make_node("Add", ["c", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "const_detector",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path


def yolov8_output(rows: list[tuple[float, ...]], nc: int, n: int = 64) -> np.ndarray:
    """rows of (cx, cy, w, h, score_0..score_nc-1) -> [1, 4 + nc, n], the rest zero-score."""
    arr = np.zeros((n, 4 + nc), np.float32)
    arr[:, 2:4] = 10.0
    for i, r in enumerate(rows):
        arr[i] = r
    return arr.T[None]


def yolov5_output(rows: list[tuple[float, ...]], nc: int, n: int = 64) -> np.ndarray:
    """rows of (cx, cy, w, h, obj, score_0..) -> [1, n, 5 + nc]."""
    arr = np.zeros((n, 5 + nc), np.float32)
    arr[:, 2:4] = 10.0
    for i, r in enumerate(rows):
        arr[i] = r
    return arr[None]
