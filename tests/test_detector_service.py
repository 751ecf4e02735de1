"""`pothole service detector` as a real process fed by a real camera driver process over a real Zenoh bus."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
from detector_onnx import constant_model, yolov8_output
from harness import Proc, collect, make_config, start, tool_bus, wait_for
from test_camera_synth import H, W, write_video

from edge import keys
from edge.config import load_config
from edge.messages import Array, CameraFrame, DetectionBoxes, Health

# the constant model's one box, at the 320 px input: centre (160, 160), 64 x 48 -> in the 160 x 120 frame
# (scale 2, 40 px padding above): x 64..96, y 48..72
EXPECTED_BOX = [64.0, 48.0, 96.0, 72.0]


def rig_config(tmp_path: Path, detector: dict[str, Any]) -> Path:
    model = constant_model(tmp_path / "const.onnx", yolov8_output([(160.0, 160.0, 64.0, 48.0, 0.8)], nc=1))

    def patch(raw: dict[str, Any]) -> None:
        raw["camera"]["front"].update({"width": W, "height": H, "fps": 30.0, "reconnect_max_s": 0.4})
        raw["detector"] = {"model": str(model), "camera": "front", **detector}

    cfgpath = make_config(tmp_path, patch)
    write_video(Path(load_config(cfgpath).camera["front"].source), 60)
    return cfgpath


def run_rig(tmp_path: Path, cfgpath: Path, n: int) -> tuple[list[CameraFrame], list[DetectionBoxes], Health | None]:
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    bus = tool_bus(cfgpath)
    frames_sub = bus.subscribe(keys.camera_frame(v, "front"), CameraFrame, depth=1000)
    boxes_sub = bus.subscribe(keys.detector_boxes(v, "front"), DetectionBoxes, depth=1000)
    health_sub = bus.subscribe(keys.health(v, "service-detector"), Health, latest=True)
    det: Proc = start(tmp_path, "detector", "service", "detector", "--config", str(cfgpath))
    cam: Proc = start(tmp_path, "camera", "driver", "camera", "--name", "front", "--config", str(cfgpath))
    try:
        boxes = [r.msg for r in collect(boxes_sub, n, 30.0)]
        assert len(boxes) == n, f"got {len(boxes)} of {n} box messages\n{det.log()[-3000:]}\n{cam.log()[-2000:]}"
        time.sleep(1.2)
        health = None
        for r in health_sub.drain():
            health = r.msg
        frames = [r.msg for r in frames_sub.drain()]
    finally:
        assert det.stop() == 0, det.log()[-3000:]
        cam.stop()
        bus.close()
    return frames, boxes, health


def test_service_publishes_boxes_with_the_frames_stamp_and_seq(tmp_path: Path) -> None:
    cfgpath = rig_config(tmp_path, {"enabled": True})
    frames, boxes, health = run_rig(tmp_path, cfgpath, 8)
    by_seq = {f.seq: f for f in frames}
    matched = [b for b in boxes if b.frame_seq in by_seq]
    assert len(matched) >= 4, "the tool saw too few of the frames the detector ran on"
    for b in matched:
        f = by_seq[b.frame_seq]
        assert b.stamp_ns == f.stamp_ns and b.clock == f.clock
        assert (b.width, b.height) == (W, H)
        np.testing.assert_allclose(b.boxes.to_numpy(), [EXPECTED_BOX], atol=1e-3)
        np.testing.assert_allclose(b.scores.to_numpy(), [0.8], atol=1e-6)
        assert b.classes.to_numpy().tolist() == [0]
        assert b.model.startswith("const.onnx@")
    assert [b.seq for b in boxes] == list(range(boxes[0].seq, boxes[0].seq + len(boxes)))
    assert health is not None and "every frame" in health.status, health


def test_every_kth_frame_runs_and_health_says_so(tmp_path: Path) -> None:
    cfgpath = rig_config(tmp_path, {"enabled": True, "every_k": 3})
    _, boxes, health = run_rig(tmp_path, cfgpath, 5)
    steps = np.diff([b.frame_seq for b in boxes])
    assert (steps >= 3).all(), steps
    assert all(b.skipped_frames >= 2 for b in boxes[1:])
    assert health is not None and "every 3-th frame" in health.status, health
    assert health.input_rates.get("frames_skipped_every_k", 0) > 0


def test_disabled_detector_does_not_start_and_the_camera_goes_on(tmp_path: Path) -> None:
    cfgpath = rig_config(tmp_path, {"enabled": False})
    cfg = load_config(cfgpath)
    bus = tool_bus(cfgpath)
    frames = bus.subscribe(keys.camera_frame(cfg.vehicle.id, "front"), CameraFrame)
    cam = start(tmp_path, "camera", "driver", "camera", "--name", "front", "--config", str(cfgpath))
    try:
        det = start(tmp_path, "detector", "service", "detector", "--config", str(cfgpath))
        assert det.popen.wait(timeout=20) == 0
        assert "detector not started: detector.enabled is false" in det.log()
        assert len(collect(frames, 5, 15.0)) == 5, cam.log()[-2000:]
    finally:
        cam.stop()
        bus.close()


def test_a_model_that_is_not_there_is_a_clear_error(tmp_path: Path) -> None:
    cfgpath = rig_config(tmp_path, {"enabled": True, "model": str(tmp_path / "missing.onnx")})
    det = start(tmp_path, "detector", "service", "detector", "--config", str(cfgpath))
    assert det.popen.wait(timeout=20) == 1
    assert "detector model not found" in det.log() and "missing.onnx" in det.log()


@pytest.mark.parametrize("spec", ["builtin:pothole-det"])
def test_the_builtin_model_name_resolves_to_the_shipped_file(spec: str) -> None:
    from edge.detect.model_path import resolve_model

    path = resolve_model(spec)
    assert path.name == "pothole-det.onnx" and path.parent.name == "models"


def test_bad_frames_are_counted_and_the_service_goes_on(tmp_path: Path) -> None:
    cfgpath = rig_config(tmp_path, {"enabled": True})
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    bus = tool_bus(cfgpath)
    pub = bus.publisher(keys.camera_frame(v, "front"), CameraFrame)
    boxes_sub = bus.subscribe(keys.detector_boxes(v, "front"), DetectionBoxes)
    health_sub = bus.subscribe(keys.health(v, "service-detector"), Health, latest=True)
    det = start(tmp_path, "detector", "service", "detector", "--config", str(cfgpath))

    def frame(seq: int, encoding: Literal["bgr8", "jpeg"], data: np.ndarray) -> CameraFrame:
        return CameraFrame(
            stamp_ns=1_000 + seq,
            recv_mono_ns=seq,
            seq=seq,
            source="test",
            width=W,
            height=H,
            encoding=encoding,
            image=Array.from_numpy(data),
        )

    try:
        assert health_sub.recv(timeout=20) is not None, det.log()
        good = np.zeros((H, W, 3), np.uint8)
        got: list[DetectionBoxes] = []
        for seq in range(40):
            if seq % 2:
                pub.put(frame(seq, "jpeg", np.frombuffer(b"not a jpeg", np.uint8)))
            else:
                pub.put(frame(seq, "bgr8", good))
            time.sleep(0.05)
            got += [r.msg for r in boxes_sub.drain()]
        got += [r.msg for r in collect(boxes_sub, 1, 1.0)]
        assert got and all(b.frame_seq % 2 == 0 and b.stamp_ns == 1_000 + b.frame_seq for b in got)
        time.sleep(1.2)
        h = [r.msg for r in health_sub.drain()][-1]
        assert h.errors.get("frame", 0) >= 1 and "JPEG data does not decode" in h.last_error
        assert det.popen.poll() is None
    finally:
        assert det.stop() == 0, det.log()[-3000:]
        bus.close()


def slow_model(path: Path, output: np.ndarray, matmuls: int, size: int = 512) -> Path:
    """The constant model made slow on purpose: ``matmuls`` chained (size x size) products that depend on the
    input (so onnxruntime cannot fold them away), their mean times 0 added to the constant output."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    a = (rng.standard_normal((size, size)) / np.sqrt(size)).astype(np.float32)
    out = output.astype(np.float32)
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Constant", [], ["shape2"], value=numpy_helper.from_array(np.array([1, 1], np.int64))),
        helper.make_node("Reshape", ["m", "shape2"], ["m2"]),
        helper.make_node("Constant", [], ["a"], value=numpy_helper.from_array(a, "a")),
        helper.make_node("Mul", ["a", "m2"], ["x0"]),
    ]
    for i in range(matmuls):
        nodes += [
            helper.make_node("MatMul", [f"x{i}", "a"], [f"p{i}"]),
            helper.make_node("Tanh", [f"p{i}"], [f"x{i + 1}"]),
        ]
    nodes += [
        helper.make_node("ReduceMean", [f"x{matmuls}"], ["s"], keepdims=0),
        helper.make_node("Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0.0, np.float32))),
        helper.make_node("Mul", ["s", "zero"], ["z"]),
        helper.make_node("Constant", [], ["c"], value=numpy_helper.from_array(out, "boxes_const")),
        helper.make_node("Add", ["c", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "slow_detector",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 320, 320])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())
    return path


def test_a_detector_slower_than_the_camera_sheds_frames_and_says_so(tmp_path: Path) -> None:
    """A model slowed on purpose; frames published (reliably) four times faster than one run takes here (timed in
    this process, so on any computer), with one frame of the sequence never sent now and then: the detector
    runs on the newest frame, sheds the others busy, reports `degraded` with what it takes, and its counters add
    up: received = processed + shed, dropped = the frames never sent."""
    from edge.detect import OnnxDetector

    model = slow_model(tmp_path / "slow.onnx", yolov8_output([(160.0, 160.0, 64.0, 48.0, 0.8)], nc=1), matmuls=16)
    det = OnnxDetector(model, threads=1)
    img = np.zeros((H, W, 3), np.uint8)
    det.detect(img)
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        det.detect(img)
        runs.append(time.perf_counter() - t0)
    period = max(0.002, float(np.median(runs)) / 4)
    n = max(40, int(3.0 / period))

    def patch(raw: dict[str, Any]) -> None:
        raw["camera"]["front"].update({"width": W, "height": H})
        raw["detector"] = {"model": str(model), "camera": "front", "enabled": True, "threads": 1}

    cfgpath = make_config(tmp_path, patch)
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    bus = tool_bus(cfgpath)
    pub = bus.publisher(keys.camera_frame(v, "front"), CameraFrame)  # reliable: what is lost, the test leaves out
    boxes_sub = bus.subscribe(keys.detector_boxes(v, "front"), DetectionBoxes, depth=10_000)
    health_sub = bus.subscribe(keys.health(v, "service-detector"), Health, depth=10_000)
    det_proc = start(tmp_path, "detector", "service", "detector", "--config", str(cfgpath))
    holes = 0
    try:
        assert wait_for(lambda: "detector running" in det_proc.log(), 30), det_proc.log()
        assert health_sub.recv(timeout=20) is not None, det_proc.log()
        time.sleep(1.0)
        seq = 0
        for i in range(n):
            if i and i % 10 == 0:
                seq += 1  # a frame the camera published that never arrived
                holes += 1
            pub.put(
                CameraFrame(
                    stamp_ns=1_000_000 + seq,
                    recv_mono_ns=time.monotonic_ns(),
                    seq=seq,
                    source="test",
                    width=W,
                    height=H,
                    encoding="bgr8",
                    image=Array.from_numpy(img),
                )
            )
            seq += 1
            time.sleep(period)
        time.sleep(1.5)
    finally:
        assert det_proc.stop() == 0, det_proc.log()[-3000:]
    healths = [r.msg for r in collect(health_sub, 10_000, 2.0)]
    boxes = [r.msg for r in boxes_sub.drain()]
    bus.close()
    degraded = [h for h in healths if h.state == "degraded"]
    assert degraded, [(h.state, h.status) for h in healths]
    assert "cannot keep up with the camera" in degraded[0].status and "raise detector.every_k" in degraded[0].status
    assert degraded[0].realtime is not None and degraded[0].realtime.shedding.startswith("taking 1 frame in ")
    final = healths[-1]
    rt = final.realtime
    assert final.state == "stopping" and rt is not None and rt.unit == "frames"
    assert rt.received == n and rt.received == rt.processed + rt.shed and rt.dropped == holes, (rt, n, holes)
    assert rt.processed == len(boxes) and rt.shed > rt.received / 2, (rt, len(boxes))
    assert sum(b.skipped_frames for b in boxes) == boxes[-1].frame_seq - boxes[0].frame_seq - len(boxes) + 1
    assert "frames_received=" in det_proc.log() and f"frames_dropped={holes}" in det_proc.log()
