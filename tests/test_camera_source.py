"""Camera sources read in-process: classification, files with and without sidecar, errors, backoff."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from test_camera_synth import H, W, codecs, mark, read_mark, write_sidecar, write_video

from drivers.camera import make_frame
from drivers.camera_source import (
    Backoff,
    CaptureSource,
    PlaybackSource,
    SourceError,
    classify,
    has_gstreamer,
    open_source,
    to_bgr,
)
from drivers.camera_stamps import SidecarError

EPOCH = 1_700_000_000_000_000_000


def test_classify() -> None:
    assert classify("0") == "device"
    assert classify("/dev/video2") == "device"
    assert classify("gst:videotestsrc ! appsink") == "gstreamer"
    assert classify("rtsp://10.0.0.5/stream1") == "url"
    assert classify("HTTP://cam.local/mjpg") == "url"
    assert classify("/tmp/run/camera.avi") == "file"


def test_missing_sources_say_what_and_why(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match=r"camera file .*nothing\.avi: not present"):
        open_source(str(tmp_path / "nothing.avi"), W, H, 30.0, None, "host")
    with pytest.raises(SourceError, match="not present"):
        open_source("/dev/video-none-here", W, H, 30.0, None, "host")
    (tmp_path / "junk.avi").write_bytes(b"not a video at all" * 100)
    with pytest.raises(SourceError, match="OpenCV cannot open it"):
        open_source(str(tmp_path / "junk.avi"), W, H, 30.0, None, "host")
    if not has_gstreamer():
        with pytest.raises(SourceError, match="without GStreamer"):
            open_source("gst:videotestsrc ! appsink", W, H, 30.0, None, "host")


@pytest.mark.parametrize("codec", codecs())
def test_file_without_sidecar_reads_every_frame_paced_by_fps(tmp_path: Path, codec: str) -> None:
    frames = write_video(tmp_path / "v.avi", 10, codec)
    src = open_source(str(tmp_path / "v.avi"), W, H, 50.0, None, "host")
    assert isinstance(src, CaptureSource)
    grabs = []
    while (g := src.read()) is not None:
        grabs.append(g)
    src.close()
    assert [g.frame_index for g in grabs] == list(range(10))
    assert all(g.clock == "host" for g in grabs)
    dues = [g.due_mono_ns for g in grabs]
    assert all(d is not None for d in dues)
    assert np.allclose(np.diff(np.array(dues, dtype=np.int64)), 20_000_000, atol=1)
    for k, g in enumerate(grabs):
        assert g.image.shape == (H, W, 3) and abs(read_mark(g.image) - mark(k)) < 4
        if codec == "FFV1":
            assert np.array_equal(g.image, frames[k])


def test_sidecar_file_gives_rebased_stamps_and_resumes(tmp_path: Path) -> None:
    video = tmp_path / "camera.avi"
    write_video(video, 6, "FFV1")
    offsets = [7_000_000 + 33_333_333 * k + (k % 2) * 1000 for k in range(6)]
    write_sidecar(tmp_path / "camera.stamps.csv", offsets)
    src = open_source(str(video), W, H, 30.0, EPOCH, "host")
    assert isinstance(src, PlaybackSource) and src.paced_by == "open"  # an epoch long past paces from opening
    grabs = []
    while (g := src.read()) is not None:
        grabs.append(g)
    assert [g.stamp_ns for g in grabs] == [EPOCH + o for o in offsets]
    assert [g.clock for g in grabs] == ["host"] * 6
    due = np.array([g.due_mono_ns for g in grabs], dtype=np.int64)
    assert np.array_equal(np.diff(due), np.diff(np.array(offsets)))
    src.close()
    again = open_source(str(video), W, H, 30.0, EPOCH, "host", start_frame=4)
    g = again.read()
    assert g is not None and g.frame_index == 4 and g.stamp_ns == EPOCH + offsets[4]
    assert abs(read_mark(g.image) - mark(4)) < 1
    again.close()


def test_epoch_now_paces_by_the_wall_clock(tmp_path: Path) -> None:
    video = tmp_path / "camera.avi"
    write_video(video, 3, "MJPG")
    write_sidecar(tmp_path / "camera.stamps.csv", [0, 100_000_000, 200_000_000])
    epoch = time.time_ns() + 500_000_000
    src = open_source(str(video), W, H, 30.0, epoch, "host")
    assert isinstance(src, PlaybackSource) and src.paced_by == "epoch"
    g = src.read()
    assert g is not None and g.due_mono_ns is not None
    wall_when_due = time.time_ns() + (g.due_mono_ns - time.monotonic_ns())
    assert abs(wall_when_due - epoch) < 20_000_000
    src.close()


def test_bad_sidecar_is_reported_not_played_as_plain_video(tmp_path: Path) -> None:
    video = tmp_path / "camera.avi"
    write_video(video, 3, "MJPG")
    (tmp_path / "camera.stamps.csv").write_text("frame,stamp_ns\n0,5\n1,4\n")
    with pytest.raises(SidecarError, match=r"camera\.stamps\.csv:3"):
        open_source(str(video), W, H, 30.0, None, "host")


def test_renamed_file_is_noticed(tmp_path: Path) -> None:
    video = tmp_path / "v.avi"
    write_video(video, 5, "MJPG")
    src = open_source(str(video), W, H, 30.0, None, "host")
    assert src.read() is not None
    time.sleep(0.3)
    assert not src.vanished()
    video.rename(tmp_path / "away.avi")
    time.sleep(0.3)
    assert src.vanished()
    src.close()


def test_backoff_doubles_to_the_cap_and_resets() -> None:
    b = Backoff(1.0)
    assert [b.next_delay() for _ in range(6)] == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0]
    b.reset()
    assert b.next_delay() == 0.1


def test_to_bgr_converts_and_rejects() -> None:
    assert to_bgr(np.zeros((4, 5), np.uint8)).shape == (4, 5, 3)
    assert to_bgr(np.zeros((4, 5, 4), np.uint8)).shape == (4, 5, 3)
    assert to_bgr(np.full((4, 5, 3), 0x1234, np.uint16)).max() == 0x12
    with pytest.raises(ValueError, match="unsupported frame dtype"):
        to_bgr(np.zeros((4, 5, 3), np.float32))


def test_make_frame_jpeg_decodes_to_the_image(tmp_path: Path) -> None:
    write_video(tmp_path / "v.avi", 1, "FFV1")
    src = open_source(str(tmp_path / "v.avi"), W, H, 30.0, None, "host")
    g = src.read()
    src.close()
    assert g is not None
    raw = make_frame(g, "bgr8", 90, 7, "test", 1)
    assert raw.encoding == "bgr8" and raw.seq == 7 and np.array_equal(raw.image.to_numpy(), g.image)
    jp = make_frame(g, "jpeg", 95, 8, "test", 1)
    assert jp.encoding == "jpeg" and (jp.width, jp.height) == (W, H) and jp.image.nbytes < g.image.nbytes
    decoded = cv2.imdecode(jp.image.to_numpy(), cv2.IMREAD_COLOR)
    assert decoded.shape == g.image.shape
    assert float(np.abs(decoded.astype(int) - g.image.astype(int)).mean()) < 3.0


@pytest.mark.parametrize(
    ("values", "keys"),
    [
        ({"record_queue_frames": 0, "reconnect_max_s": 0.0}, ["record_queue_frames", "reconnect_max_s"]),
        ({"record_codec": "H264"}, ["record_codec"]),
        ({"playback_clock": "pps"}, ["playback_clock"]),
    ],
)
def test_config_checks_the_camera_settings(tmp_path: Path, values: dict[str, object], keys: list[str]) -> None:
    from harness import make_config

    from edge.config import ConfigError

    def patch(raw: dict[str, Any]) -> None:
        raw["camera"]["front"].update(values)

    with pytest.raises(ConfigError) as err:
        make_config(tmp_path, patch)
    for key in keys:
        assert f"camera.front.{key}" in str(err.value)
