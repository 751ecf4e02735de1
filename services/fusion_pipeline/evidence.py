"""Evidence: the buffered frame in which a pothole's outline is largest and fully in view, outline drawn, as a
JPEG crop.

Frames are kept for ``buffer_s`` (every ``keep_every``-th frame, to bound memory: a 1280 x 720 BGR frame is
2.8 MB). The outline (odometry frame, on the road) is put into each frame's vehicle frame with the odometry
pose at the frame's stamp and projected with the camera's calibration; the frame where its projected area is
largest with every vertex inside the image wins. Frames older than ``buffer_s`` before the observation are not
evidence (a camera that stopped leaves its last frames behind: they show the road from far back), nor is a frame
where the outline covers fewer than ``MIN_AREA_PX`` pixels (a sliver on the horizon shows nothing).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from edge.config.schema import CameraConfig
from edge.messages import CameraFrame
from edge.messages.frame_decode import FrameDecodeError, frame_image
from edge.transforms import camera_matrix, dist_coeffs, vehicle_to_optical
from services.fusion_pipeline.egomotion import Odometry, inverse

MIN_AREA_PX = 256.0  # the outline's projected area at least (16 x 16 pixels) for a frame to be evidence


@dataclass
class BufferedFrame:
    stamp_ns: int
    image: np.ndarray  # (H, W, 3) uint8 BGR
    pose: tuple[float, float, float] | None  # odometry pose at the stamp (None: no odometry then)


class Projector:
    """Vehicle-frame points -> pixels through the camera's extrinsic and intrinsics (cv2.projectPoints)."""

    def __init__(self, cam: CameraConfig) -> None:
        t = vehicle_to_optical(cam.extrinsic)
        self.rvec, _ = cv2.Rodrigues(t[:3, :3])
        self.tvec = t[:3, 3].reshape(3, 1)
        self.r, self.t = t[:3, :3], t[:3, 3]
        self.k = camera_matrix(cam.intrinsics)
        self.dist = dist_coeffs(cam.intrinsics)
        self.width, self.height = cam.width, cam.height

    def project(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pixels (N, 2), in front of the camera (N,))."""
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        front = (p @ self.r.T + self.t)[:, 2] > 0.1
        uv = np.full((p.shape[0], 2), np.nan)
        if front.any():
            proj, _ = cv2.projectPoints(p[front].reshape(-1, 1, 3), self.rvec, self.tvec, self.k, self.dist)
            uv[front] = proj.reshape(-1, 2)
        return uv, front


class FrameBuffer:
    def __init__(self, buffer_s: float = 1.5, keep_every: int = 3) -> None:
        self.buffer_ns = int(buffer_s * 1e9)
        self.keep_every = max(1, keep_every)
        self.frames: deque[BufferedFrame] = deque()
        self._n = 0
        self.bad = 0

    def add(self, msg: CameraFrame, odo: Odometry) -> BufferedFrame | None:
        self._n += 1
        if (self._n - 1) % self.keep_every:
            return None
        try:
            img = frame_image(msg)
        except FrameDecodeError:
            self.bad += 1  # counted, not raised: a bad frame is no evidence and must not stop the sweeps
            return None
        pose = None
        if odo.ready:
            px, py, pyaw = odo.pose_at(msg.stamp_ns)
            pose = (float(px[0]), float(py[0]), float(pyaw[0]))
        f = BufferedFrame(msg.stamp_ns, img, pose)
        self.frames.append(f)
        self.expire(msg.stamp_ns)
        return f

    def expire(self, now_ns: int) -> int:
        """Drop the frames more than buffer_s older than now_ns (also when no new frame comes); how many."""
        n = 0
        while self.frames and now_ns - self.frames[0].stamp_ns > self.buffer_ns:
            self.frames.popleft()
            n += 1
        return n

    def nearest(self, stamp_ns: int, tol_ns: int = 100_000_000) -> BufferedFrame | None:
        best = min(self.frames, key=lambda f: abs(f.stamp_ns - stamp_ns), default=None)
        return best if best is not None and abs(best.stamp_ns - stamp_ns) <= tol_ns else None


def best_crop(
    frames: deque[BufferedFrame] | list[BufferedFrame],
    outline_odo: np.ndarray,
    proj: Projector,
    *,
    margin_px: int = 24,
    quality: int = 85,
    min_area_px: float = MIN_AREA_PX,
) -> tuple[bytes | None, int | None]:
    """(JPEG bytes, the frame's stamp) of the frame where the outline is largest and fully in view; (None, None)
    when it is in no frame, or covers fewer than min_area_px pixels in each."""
    if outline_odo.shape[0] < 3:
        return None, None
    best: tuple[float, BufferedFrame, np.ndarray] | None = None
    for f in frames:
        if f.pose is None:
            continue
        vx, vy = inverse(f.pose, outline_odo[:, 0], outline_odo[:, 1])
        uv, front = proj.project(np.column_stack([vx, vy, np.zeros_like(vx)]))
        if not front.all():
            continue
        h, w = f.image.shape[:2]
        if uv[:, 0].min() < 0 or uv[:, 1].min() < 0 or uv[:, 0].max() >= w or uv[:, 1].max() >= h:
            continue
        area = abs(float(cv2.contourArea(uv.astype(np.float32))))
        if area < min_area_px:
            continue
        if best is None or area > best[0]:
            best = (area, f, uv)
    if best is None:
        return None, None
    _, f, uv = best
    h, w = f.image.shape[:2]
    x0 = max(int(uv[:, 0].min()) - margin_px, 0)
    y0 = max(int(uv[:, 1].min()) - margin_px, 0)
    x1 = min(int(uv[:, 0].max()) + margin_px, w)
    y1 = min(int(uv[:, 1].max()) + margin_px, h)
    crop = np.ascontiguousarray(f.image[y0:y1, x0:x1])
    pts = np.rint(uv - [x0, y0]).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(crop, [pts], True, (0, 0, 255), 2, cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return (bytes(buf) if ok else None), f.stamp_ns
