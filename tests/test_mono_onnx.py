"""The onnx depth path: a tiny relative-depth model built with onnx.helper is loaded and its output used exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.mono_pipeline.depth_onnx import OnnxDepth
from services.mono_pipeline.depth_source import DepthError, FramePair

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

H, W = 48, 64


def red_times_two_model(path: Path) -> Path:
    """depth [1, 1, H, W] = 2 * image[:, 0:1] (the R channel of the RGB input)."""
    nodes = [
        helper.make_node("Constant", [], ["st"], value=numpy_helper.from_array(np.array([0], np.int64))),
        helper.make_node("Constant", [], ["en"], value=numpy_helper.from_array(np.array([1], np.int64))),
        helper.make_node("Constant", [], ["ax"], value=numpy_helper.from_array(np.array([1], np.int64))),
        helper.make_node("Slice", ["image", "st", "en", "ax"], ["r"]),
        helper.make_node("Constant", [], ["two"], value=numpy_helper.from_array(np.array(2.0, np.float32))),
        helper.make_node("Mul", ["r", "two"], ["depth"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_depth",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, H, W])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, H, W])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path


@pytest.mark.parametrize("output", ["depth", "disparity"])
def test_model_output_is_the_patch_exactly(tmp_path: Path, output: str) -> None:
    src = OnnxDepth(red_times_two_model(tmp_path / "d.onnx"), output=output)
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    pair = FramePair(current=bgr[:, :, 0], current_stamp_ns=1, bgr=bgr)
    p = src.patch(pair, (10, 5, 40, 30))
    expect = 2.0 * bgr[5:30, 10:40, 2].astype(np.float32) / 255.0  # R is the third BGR channel
    sign = 1.0 if output == "depth" else -1.0
    assert p.kind == "relative" and p.depth.shape == (25, 30)
    np.testing.assert_array_equal(p.depth, sign * expect)


def test_missing_or_bad_model_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(DepthError, match="does not exist"):
        OnnxDepth(tmp_path / "none.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(DepthError, match="cannot be loaded"):
        OnnxDepth(bad)
