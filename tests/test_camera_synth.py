"""Synthetic camera videos for the camera tests (written with cv2.VideoWriter), and checks of them."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

W, H = 160, 120
MARK = 16  # the top-left MARK x MARK block carries the frame number as its grey level


def frame_image(k: int, w: int = W, h: int = H) -> np.ndarray:
    """Frame k: a gradient background, a bright square that moves with k, the top-left block at level mark(k)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:, :, 0] = np.linspace(0, 200, w, dtype=np.uint8)[None, :]
    img[:, :, 1] = np.linspace(0, 200, h, dtype=np.uint8)[:, None]
    img[:, :, 2] = 60
    x = 20 + (3 * k) % (w - 40)
    img[60:80, x : x + 20] = 250
    img[:MARK, :MARK] = mark(k)
    return img


def mark(k: int) -> int:
    return (17 + 23 * k) % 200 + 20


def read_mark(img: np.ndarray) -> float:
    return float(img[2 : MARK - 2, 2 : MARK - 2].mean())


def codecs() -> list[str]:
    """MJPG always; FFV1 when this OpenCV's FFmpeg can write it."""
    return ["MJPG", "FFV1"]


def write_video(path: Path, n: int, codec: str = "MJPG", fps: float = 30.0, start: int = 0) -> list[np.ndarray]:
    """Write frames start..start+n-1 to ``path`` (atomically: a temporary name renamed into place)."""
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    writer = cv2.VideoWriter(str(tmp), cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*codec), fps, (W, H))
    if not writer.isOpened():
        pytest.skip(f"this OpenCV cannot write {codec}")
    frames = [frame_image(start + k) for k in range(n)]
    for f in frames:
        writer.write(f)
    writer.release()
    os.replace(tmp, path)
    return frames


def write_sidecar(path: Path, stamps: list[int], comment: str = "") -> None:
    tmp = path.with_name(".tmp-" + path.name)
    rows = "".join(f"{i},{s}\n" for i, s in enumerate(stamps))
    tmp.write_text((comment + "\n" if comment else "") + "frame,stamp_ns\n" + rows)
    os.replace(tmp, path)


@pytest.mark.parametrize("codec", codecs())
def test_written_video_reads_back_frame_by_frame(tmp_path: Path, codec: str) -> None:
    frames = write_video(tmp_path / "v.avi", 12, codec)
    cap = cv2.VideoCapture(str(tmp_path / "v.avi"))
    got = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        got.append(img)
    assert len(got) == 12
    for k, (a, b) in enumerate(zip(frames, got, strict=True)):
        assert abs(read_mark(b) - mark(k)) < 4
        if codec == "FFV1":
            assert np.array_equal(a, b)
