"""`pothole service detector` as a real process fed by a real camera driver process over a real Zenoh bus."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from detector_onnx import constant_model, yolov8_output
from harness import Proc, collect, make_config, start, tool_bus
from test_camera_synth import H, W, write_video

from edge import keys
from edge.config import load_config
from edge.messages import CameraFrame, DetectionBoxes, Health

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
    from edge.messages import Array

    cfgpath = rig_config(tmp_path, {"enabled": True})
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    bus = tool_bus(cfgpath)
    pub = bus.publisher(keys.camera_frame(v, "front"), CameraFrame)
    boxes_sub = bus.subscribe(keys.detector_boxes(v, "front"), DetectionBoxes)
    health_sub = bus.subscribe(keys.health(v, "service-detector"), Health, latest=True)
    det = start(tmp_path, "detector", "service", "detector", "--config", str(cfgpath))

    def frame(seq: int, encoding: str, data: np.ndarray) -> CameraFrame:
        return CameraFrame(
            stamp_ns=1_000 + seq,
            recv_mono_ns=seq,
            seq=seq,
            source="test",
            width=W,
            height=H,
            encoding=encoding,
            image=Array.from_numpy(data),
        )  # type: ignore[arg-type]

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
