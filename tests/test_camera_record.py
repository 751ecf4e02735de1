"""The camera recorder: segments with sidecars, rotation by size, pruning, never blocking, replay."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from test_camera_synth import H, W, frame_image

from drivers.camera_record import Recorder
from drivers.camera_source import Grab, PlaybackSource, open_source
from drivers.camera_stamps import read_sidecar, sidecar_path
from edge.config.schema import Record

EPOCH = 1_700_000_000_000_000_000


def grabs(n: int, start: int = 0) -> list[Grab]:
    return [Grab(frame_image(k), k, EPOCH + k * 33_333_333, "gnss", 0) for k in range(start, start + n)]


def test_recording_replays_to_the_same_frames_and_stamps(tmp_path: Path) -> None:
    rec = Recorder(Record(dir=str(tmp_path / "rec")), "front", codec="FFV1", queue_frames=64)
    sent = grabs(20)
    for g in sent:
        assert rec.offer(g)
    rec.close()
    assert rec.dropped == 0 and rec.written == 20 and len(rec.segments) == 1
    seg = rec.segments[0]
    sc = read_sidecar(sidecar_path(seg))
    assert sc.time == "absolute" and sc.clock == "gnss"
    src = open_source(str(seg), W, H, 30.0, None, "host")
    assert isinstance(src, PlaybackSource)
    back = []
    while (g := src.read()) is not None:
        back.append(g)
    src.close()
    assert len(back) == 20
    for a, b in zip(sent, back, strict=True):
        assert b.stamp_ns == a.stamp_ns and b.clock == "gnss" and b.frame_index == a.frame_index
        assert np.array_equal(a.image, b.image)


def test_segments_rotate_by_size_and_the_oldest_go(tmp_path: Path) -> None:
    # FFmpeg's writer reaches the disk in 256 KiB blocks, so a segment closes within that of max_bytes
    rec = Recorder(Record(dir=str(tmp_path), max_bytes=300_000, max_files=3), "front", codec="MJPG", queue_frames=400)
    rng = np.random.default_rng(1)
    for k in range(200):  # noise frames: about 15 kB each as JPEG
        rec.offer(Grab(rng.integers(0, 255, (H, W, 3), np.uint8), k, EPOCH + k * 33_333_333, "gnss", 0))
    rec.close()
    assert rec.dropped == 0
    assert len(rec.segments) > 3
    left = sorted(tmp_path.glob("front-*.avi"))
    assert left == sorted(rec.segments[-3:])
    assert all(sidecar_path(v).exists() for v in left)
    assert sorted(tmp_path.glob("*.stamps.csv")) == sorted(sidecar_path(v) for v in left)
    rows = [len(read_sidecar(sidecar_path(v))) for v in rec.segments[-3:]]
    assert sum(rows) > 0 and all(r > 0 for r in rows)
    # each segment's stamps continue where the previous one stopped (nothing lost at a rotation)
    firsts = [int(read_sidecar(sidecar_path(v)).stamps_ns[0]) for v in rec.segments[-3:]]
    assert firsts[1] == firsts[0] + rows[0] * 33_333_333 and firsts[2] == firsts[1] + rows[1] * 33_333_333


def test_offer_never_blocks_and_counts_what_it_drops(tmp_path: Path) -> None:
    rec = Recorder(Record(dir=str(tmp_path)), "front", codec="FFV1", queue_frames=2)
    big = [Grab(np.full((720, 1280, 3), k, np.uint8), k, EPOCH + k, "host", 0) for k in range(40)]
    t0 = time.perf_counter()
    accepted = sum(rec.offer(g) for g in big)
    spent = time.perf_counter() - t0
    rec.close(timeout=10.0)
    assert rec.dropped == 40 - accepted and rec.dropped > 0
    assert rec.written == accepted
    assert len(read_sidecar(sidecar_path(rec.segments[0]))) == accepted
    assert spent < 2.0  # 40 offers of 2.7 MB frames: far less than writing them would take


def test_unwritable_dir_is_reported_not_raised(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    errors: list[tuple[str, str]] = []
    rec = Recorder(Record(dir=str(blocker / "sub")), "front", on_error=lambda k, m: errors.append((k, m)))
    for g in grabs(3):
        rec.offer(g)
    rec.close()
    assert rec.written == 0 and rec.dropped == 3
    assert errors and errors[0][0] == "record" and str(blocker / "sub") in errors[0][1]
