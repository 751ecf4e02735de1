"""The one camera-frame decoder (edge/messages/frame_decode.py): good raw and JPEG frames give their BGR image;
a corrupt JPEG, a raw image of the wrong size or layout and a JPEG of another size raise FrameDecodeError naming
the frame; fusion's frame buffer counts what the decoder rejects. Frames go over the real wire codec."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from edge.messages import Array, CameraFrame, MessageDecodeError, decode, encode
from edge.messages.frame_decode import FrameDecodeError, frame_image
from services.fusion_pipeline.egomotion import Odometry
from services.fusion_pipeline.evidence import FrameBuffer

W, H = 64, 48


def _image() -> np.ndarray:
    """A smooth BGR test image (JPEG keeps it within a few levels)."""
    x = np.linspace(0, 255, W, dtype=np.float64)[None, :]
    y = np.linspace(0, 255, H, dtype=np.float64)[:, None]
    return np.stack([x + 0 * y, y + 0 * x, (x + y) / 2], axis=2).astype(np.uint8)


def _frame(data: np.ndarray, encoding: str = "bgr8", width: int = W, height: int = H, seq: int = 7) -> CameraFrame:
    """A frame as a subscriber receives it: encoded, then decoded by the wire codec."""
    msg = CameraFrame(
        stamp_ns=1_000_000,
        recv_mono_ns=5,
        seq=seq,
        source="driver-camera-front",
        width=width,
        height=height,
        encoding=encoding,  # type: ignore[arg-type]
        image=Array.from_numpy(data),
    )
    return decode(encode(msg), CameraFrame)


def _jpeg(img: np.ndarray) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.reshape(-1)


def test_a_good_raw_frame_is_its_pixels() -> None:
    img = _image()
    out = frame_image(_frame(img))
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert np.array_equal(out, img)


def test_a_good_jpeg_frame_decodes_to_its_image() -> None:
    img = _image()
    out = frame_image(_frame(_jpeg(img), "jpeg"))
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert np.abs(out.astype(np.int16) - img.astype(np.int16)).max() <= 12


def test_a_corrupt_jpeg_raises_naming_the_frame() -> None:
    with pytest.raises(FrameDecodeError) as err:
        frame_image(_frame(np.frombuffer(b"not a jpeg at all", np.uint8), "jpeg", seq=41))
    e = err.value
    assert isinstance(e, MessageDecodeError)  # the messages' one error type catches it too
    assert (e.source, e.seq, e.reason) == ("driver-camera-front", 41, "JPEG data does not decode")
    assert str(e) == "driver-camera-front seq 41: JPEG data does not decode"


def test_a_truncated_jpeg_and_an_empty_one_raise() -> None:
    data = _jpeg(_image())
    with pytest.raises(FrameDecodeError):
        frame_image(_frame(data[:20], "jpeg"))
    with pytest.raises(FrameDecodeError, match="non-empty uint8"):
        frame_image(_frame(np.zeros(0, np.uint8), "jpeg"))


def test_a_raw_frame_of_the_wrong_size_raises_with_both_sizes() -> None:
    half = _image()[:, : W // 2]
    with pytest.raises(FrameDecodeError) as err:
        frame_image(_frame(np.ascontiguousarray(half), seq=3))
    assert err.value.seq == 3
    assert err.value.reason == f"image is {W // 2}x{H} but the frame says {W}x{H}"


def test_a_raw_frame_that_is_not_bgr_raises() -> None:
    gray = cv2.cvtColor(_image(), cv2.COLOR_BGR2GRAY)
    with pytest.raises(FrameDecodeError, match=r"expected \(H, W, 3\) uint8, got uint8 \(48, 64\)"):
        frame_image(_frame(gray))
    with pytest.raises(FrameDecodeError, match="got float32"):
        frame_image(_frame(_image().astype(np.float32)))


def test_a_jpeg_of_another_size_than_the_frame_says_raises() -> None:
    with pytest.raises(FrameDecodeError, match=f"image is {W}x{H} but the frame says {W * 2}x{H}"):
        frame_image(_frame(_jpeg(_image()), "jpeg", width=W * 2))


def test_fusions_frame_buffer_counts_the_frames_the_decoder_rejects() -> None:
    buf = FrameBuffer(buffer_s=10.0, keep_every=1)
    odo = Odometry()
    assert buf.add(_frame(_image()), odo) is not None
    assert buf.add(_frame(np.frombuffer(b"garbage", np.uint8), "jpeg"), odo) is None
    assert buf.add(_frame(np.ascontiguousarray(_image()[:, :10])), odo) is None
    assert buf.bad == 2 and len(buf.frames) == 1
