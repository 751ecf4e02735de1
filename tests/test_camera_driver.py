"""The camera driver as a real process (`python -m edge driver camera --name front`) on a real Zenoh bus."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from harness import Proc, collect, make_config, start, tool_bus
from test_camera_synth import H, W, mark, read_mark, write_sidecar, write_video

from drivers.camera_source import PlaybackSource, open_source
from edge import keys
from edge.bus import Bus, Subscription
from edge.config import load_config
from edge.messages import CameraFrame, Health

PROC = "driver-camera-front"
EPOCH = 1_700_000_000_000_000_000


def camera_config(tmp_path: Path, **cam: Any) -> Path:
    def patch(raw: dict[str, Any]) -> None:
        raw["camera"]["front"].update({"width": W, "height": H, "fps": 30.0, "reconnect_max_s": 0.4, **cam})

    return make_config(tmp_path, patch)


class Rig:
    """A driver process, a tool session, the frame and health subscriptions."""

    def __init__(self, tmp_path: Path, cfgpath: Path, *extra: str) -> None:
        cfg = load_config(cfgpath)
        self.source = Path(cfg.camera["front"].source)
        args = ("driver", "camera", "--name", "front", "--config", str(cfgpath), *extra)
        self.proc: Proc = start(tmp_path, "camera", *args)
        self.bus: Bus = tool_bus(cfgpath)
        v = cfg.vehicle.id
        self.frames: Subscription[CameraFrame] = self.bus.subscribe(keys.camera_frame(v, "front"), CameraFrame)
        self.health: Subscription[Health] = self.bus.subscribe(keys.health(v, PROC), Health, latest=True)

    def wait_health(self, pred: Callable[[Health], bool], timeout: float = 10.0) -> Health:
        deadline = time.monotonic() + timeout
        last: Health | None = None
        while time.monotonic() < deadline:
            item = self.health.recv(timeout=0.2)
            if item is not None:
                last = item.msg
                if pred(last):
                    return last
        raise AssertionError(f"health never matched; last: {last}\nlog:\n{self.proc.log()[-3000:]}")

    def take(self, n: int, timeout: float = 10.0) -> list[CameraFrame]:
        got = [r.msg for r in collect(self.frames, n, timeout)]
        assert len(got) == n, f"got {len(got)} of {n} frames\nlog:\n{self.proc.log()[-3000:]}"
        return got

    def stop(self) -> int:
        self.bus.close()
        return self.proc.stop()


@pytest.fixture
def rigs() -> Iterator[list[Rig]]:
    made: list[Rig] = []
    yield made
    for r in made:
        r.stop()


def image_of(f: CameraFrame) -> np.ndarray:
    if f.encoding == "jpeg":
        return cv2.imdecode(f.image.to_numpy(), cv2.IMREAD_COLOR)
    return f.image.to_numpy()


@pytest.mark.parametrize(("codec", "encoding"), [("MJPG", "bgr8"), ("FFV1", "bgr8"), ("FFV1", "jpeg")])
def test_video_file_comes_out_frame_by_frame(tmp_path: Path, rigs: list[Rig], codec: str, encoding: str) -> None:
    rig = Rig(tmp_path, camera_config(tmp_path, encoding=encoding))
    rigs.append(rig)
    h = rig.wait_health(lambda h: h.device_state == "reconnecting" and h.errors.get("open", 0) >= 1)
    assert "not present" in h.last_error
    written = write_video(rig.source, 30, codec)
    frames = rig.take(30)
    assert [f.frame_index for f in frames] == list(range(30))
    assert [f.seq for f in frames] == list(range(30))
    assert all(f.clock == "host" and f.encoding == encoding and (f.width, f.height) == (W, H) for f in frames)
    stamps = np.array([f.stamp_ns for f in frames])
    assert np.all(np.diff(stamps) > 0)
    assert np.all(np.diff(np.array([f.recv_mono_ns for f in frames])) > 0)
    assert np.median(np.diff(stamps)) == pytest.approx(1e9 / 30, rel=0.3)  # paced at the configured FPS
    for k, f in enumerate(frames):
        img = image_of(f)
        assert img.shape == (H, W, 3) and abs(read_mark(img) - mark(k)) < 4
        if codec == "FFV1" and encoding == "bgr8":
            assert np.array_equal(img, written[k])
    rig.wait_health(lambda h: h.device_state == "open" or h.output_rates.get("frames", 0) > 0)
    assert rig.stop() == 0  # SIGTERM: a clean stop


def test_sidecar_sets_the_stamps_and_a_new_file_is_played_after_the_end(tmp_path: Path, rigs: list[Rig]) -> None:
    rig = Rig(tmp_path, camera_config(tmp_path), "--epoch-ns", str(EPOCH))
    rigs.append(rig)
    rig.wait_health(lambda h: h.device_state == "reconnecting")
    side = rig.source.with_name("camera.stamps.csv")
    offsets = [5_000_000 + 33_333_333 * k + (k % 3) * 100_000 for k in range(10)]
    write_sidecar(side, offsets)  # the sidecar first, then the video: the video's arrival is the signal
    write_video(rig.source, 10, "MJPG")
    frames = rig.take(10)
    assert frames[0].stamp_ns == EPOCH + offsets[0]
    assert [f.stamp_ns for f in frames] == [EPOCH + o for o in offsets]
    assert [f.frame_index for f in frames] == list(range(10))
    assert all(f.clock == "host" for f in frames)  # rebased to a host-clock epoch (playback_clock default)
    rig.wait_health(lambda h: h.device_state == "ended")
    assert rig.proc.popen.poll() is None
    assert collect(rig.frames, 1, 0.6) == []  # ended: nothing more until a new file
    offsets2 = [k * 50_000_000 for k in range(6)]
    write_sidecar(side, offsets2)
    time.sleep(0.3)  # a changed sidecar alone is not a new file
    assert collect(rig.frames, 1, 0.3) == []
    write_video(rig.source, 6, "MJPG", start=100)
    again = rig.take(6)
    assert [f.frame_index for f in again] == list(range(6))
    assert [f.seq for f in again] == list(range(10, 16))
    assert [f.stamp_ns for f in again] == [EPOCH + o for o in offsets2]
    assert all(abs(read_mark(image_of(f)) - mark(100 + k)) < 4 for k, f in enumerate(again))
    rig.wait_health(lambda h: h.device_state == "ended")
    assert rig.stop() == 0


def test_vanished_file_is_reported_retried_and_resumed(tmp_path: Path, rigs: list[Rig]) -> None:
    rig = Rig(tmp_path, camera_config(tmp_path))
    rigs.append(rig)
    rig.wait_health(lambda h: h.device_state == "reconnecting")
    write_video(rig.source, 60, "MJPG")
    first = rig.take(12)
    away = rig.source.with_name("moved.avi")
    os.rename(rig.source, away)
    h = rig.wait_health(lambda h: h.device_state == "reconnecting" and h.errors.get("source", 0) >= 1)
    assert "vanished" in h.last_error or "not present" in h.last_error
    time.sleep(0.5)
    before = first + [r.msg for r in rig.frames.drain()]
    last = before[-1].frame_index
    assert [f.frame_index for f in before] == list(range(last + 1))
    assert last < 59
    os.rename(away, rig.source)
    rest = rig.take(59 - last)
    assert [f.frame_index for f in rest] == list(range(last + 1, 60))  # resumed where it stopped
    assert [f.seq for f in rest] == list(range(last + 1, 60))
    assert all(abs(read_mark(image_of(f)) - mark(f.frame_index)) < 4 for f in rest)
    rig.wait_health(lambda h: h.device_state in ("open", "reconnecting") and h.errors.get("source", 0) >= 1)
    assert rig.stop() == 0


def test_bad_sidecar_is_counted_in_health(tmp_path: Path, rigs: list[Rig]) -> None:
    rig = Rig(tmp_path, camera_config(tmp_path))
    rigs.append(rig)
    rig.source.with_name("camera.stamps.csv").write_text("frame,stamp_ns\n0,10\n1,9\n")
    write_video(rig.source, 3, "MJPG")
    h = rig.wait_health(lambda h: h.errors.get("sidecar", 0) >= 1)
    assert "camera.stamps.csv:3" in h.last_error and h.device_state == "reconnecting"
    assert collect(rig.frames, 1, 0.5) == []
    assert rig.proc.popen.poll() is None
    assert rig.stop() == 0


def test_recorded_run_replays_to_the_same_frames(tmp_path: Path, rigs: list[Rig]) -> None:
    rec_dir = tmp_path / "rec"
    cfgpath = camera_config(tmp_path, record={"dir": str(rec_dir)}, record_codec="FFV1")
    rig = Rig(tmp_path, cfgpath, "--epoch-ns", str(EPOCH))
    rigs.append(rig)
    rig.wait_health(lambda h: h.device_state == "reconnecting")
    offsets = [33_333_333 * k for k in range(15)]
    write_sidecar(rig.source.with_name("camera.stamps.csv"), offsets)
    write_video(rig.source, 15, "MJPG")
    live = rig.take(15)
    rig.wait_health(lambda h: h.device_state == "ended")
    assert rig.stop() == 0
    segments = sorted(rec_dir.glob("front-*.avi"))
    assert len(segments) == 1
    src = open_source(str(segments[0]), W, H, 30.0, None, "host")
    assert isinstance(src, PlaybackSource)
    replayed = []
    while (g := src.read()) is not None:
        replayed.append(g)
    src.close()
    assert len(replayed) == len(live)
    for f, g in zip(live, replayed, strict=True):
        assert g.stamp_ns == f.stamp_ns and g.clock == f.clock
        assert np.array_equal(g.image, f.image.to_numpy())
