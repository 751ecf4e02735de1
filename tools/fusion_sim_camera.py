"""In-process simulated camera frames for the fusion pipeline, in step with tools/fusion_sim.SimDrive's sweeps.

Frames are rendered by the simulator's camera (tools/sim/camera.py: the same surface, trajectory and seed as the
drive) and wrapped as bgr8 CameraFrame messages stamped start_ns + k / fps. Only the frames asked for are
rendered (every ``every``-th, optionally only those a predicate on the drive time keeps), since a 1280 x 720
frame costs tens of milliseconds. :meth:`CameraFeed.interleave` hands out, with each sweep, the frames taken up
to the sweep's newest point, so a consumer sees them in the order a live system would. Rendered frames are
cached (2.8 MB each) so that several runs over the same drive render each frame once.

Ground truth in the image: :meth:`CameraFeed.project_world` projects world points with the renderer's own
camera model (the true 3-D body pose, the body-frame ray [1, -(u - cx) / fx, -(v - cy) / fy]), independent of
edge/transforms.py's optical-frame transform that the pipeline uses, and :func:`pothole_outline` gives a simulated
pothole's rim as world points on the road.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from edge.config.schema import CameraConfig
from edge.messages import Array, CameraFrame
from tools.fusion_sim import SimDrive, SimStep
from tools.sim.camera import CameraSim
from tools.sim.potholes import Pothole
from tools.sim.surface import Surface
from tools.sim.vehicle import rpy_matrix


class CameraFeed:
    """The drive's camera frames (stamps: start_ns + k / fps, like the drive's other sensors)."""

    def __init__(
        self,
        drive: SimDrive,
        camera: str | None = None,
        *,
        every: int = 3,
        keep: Callable[[float], bool] | None = None,
        cache: bool = True,
    ) -> None:
        name = camera or drive.cfg.fusion.camera
        if name not in drive.cfg.camera:
            raise ValueError(f"camera {name!r}: the config has no [camera.{name}] section")
        if every < 1:
            raise ValueError(f"every must be >= 1; got {every}")
        self.drive = drive
        self.name = name
        self.cam_cfg: CameraConfig = drive.cfg.camera[name]
        self.sim = CameraSim(drive.surface, drive.traj, self.cam_cfg, drive.scenario.seed)
        self.every = every
        self.keep = keep
        self.fed: list[int] = []  # stamps of the frames handed out by the latest interleave, in order
        self._cache: dict[int, CameraFrame] | None = {} if cache else None  # rendered frames, by index
        r = self.cam_cfg.extrinsic.rpy_deg
        self._r_ext = rpy_matrix(*(math.radians(a) for a in r))
        self._t_ext = np.asarray(self.cam_cfg.extrinsic.xyz_m, dtype=np.float64)

    def stamp_ns(self, k: int) -> int:
        return self.drive.start_ns + round(self.sim.frame_time(k) * 1e9)

    def wanted(self, stop_s: float | None = None) -> list[int]:
        """Indices of the frames this feed renders (none at or after stop_s: the camera stops there)."""
        out = []
        for k in range(0, self.sim.n_frames(), self.every):
            t = self.sim.frame_time(k)
            if stop_s is not None and t >= stop_s:
                break
            if self.keep is None or self.keep(t):
                out.append(k)
        return out

    def frame(self, k: int) -> CameraFrame:
        """Frame k as a bgr8 message (rendered once when the feed caches)."""
        if self._cache is not None and k in self._cache:
            return self._cache[k]
        img = self.sim.render(k)
        h, w = img.shape[:2]
        msg = CameraFrame(
            stamp_ns=self.stamp_ns(k),
            recv_mono_ns=0,
            seq=k,
            source=f"sim-camera-{self.name}",
            clock="pps",
            width=w,
            height=h,
            encoding="bgr8",
            image=Array.from_numpy(img),
            frame_index=k,
        )
        if self._cache is not None:
            self._cache[k] = msg
        return msg

    def index_of(self, stamp_ns: int) -> int:
        """The frame index of a stamp this feed gave."""
        return round((stamp_ns - self.drive.start_ns) / 1e9 * self.cam_cfg.fps)

    def interleave(
        self, steps: Iterable[SimStep], stop_s: float | None = None
    ) -> Iterator[tuple[SimStep, list[CameraFrame]]]:
        """Each sweep with the frames taken since the previous sweep's newest point, up to its own (none at or
        after the drive time stop_s)."""
        todo = self.wanted(stop_s)
        self.fed = []
        i = 0
        for st in steps:
            toff = st.scan.t_offset_s.to_numpy()
            t_end = st.t_s + (float(toff.max()) if toff.size else 0.0)
            frames = []
            while i < len(todo) and self.sim.frame_time(todo[i]) <= t_end:
                f = self.frame(todo[i])
                self.fed.append(f.stamp_ns)
                frames.append(f)
                i += 1
            yield st, frames

    def drive_time(self, stamp_ns: int) -> float:
        return (stamp_ns - self.drive.start_ns) / 1e9

    def project_world(self, t_s: float, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pixels (N, 2), in front of the camera (N,)) of world points (east, north, up) at drive time t_s."""
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        pose = self.drive.traj.pose(t_s)
        rb = pose.rotation()[0]
        o = np.array([pose.x[0], pose.y[0], pose.z[0]]) + rb @ self._t_ext
        m = rb @ self._r_ext  # world from camera body (x forward, y left, z up)
        d = (p - o) @ m  # camera body coordinates
        front = d[:, 0] > 0.1
        k = self.cam_cfg.intrinsics
        with np.errstate(divide="ignore", invalid="ignore"):
            u = k.cx - k.fx * d[:, 1] / d[:, 0]
            v = k.cy - k.fy * d[:, 2] / d[:, 0]
        uv = np.column_stack([u, v])
        uv[~front] = np.nan
        return uv, front

    def box_of(self, t_s: float, xyz: np.ndarray, pad_px: float = 0.0) -> tuple[float, float, float, float] | None:
        """The pixel bounding box (x0, y0, x1, y1) of world points at t_s; None unless all are in the image."""
        uv, front = self.project_world(t_s, xyz)
        if not front.all():
            return None
        x0, y0 = uv.min(axis=0) - pad_px
        x1, y1 = uv.max(axis=0) + pad_px
        if x0 < 0 or y0 < 0 or x1 >= self.cam_cfg.width or y1 >= self.cam_cfg.height:
            return None
        return float(x0), float(y0), float(x1), float(y1)


def pothole_outline(surface: Surface, p: Pothole, n: int = 72) -> np.ndarray:
    """(n, 3) world points on a simulated pothole's rim (its irregular outline), at the intact road's height."""
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    r = p.radius(th)
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    lx, ly = r * np.cos(th), r * np.sin(th)
    x = p.cx + c * lx - s * ly
    y = p.cy + s * lx + c * ly
    return np.column_stack([x, y, surface.base_height(x, y)])


def vehicle_of_world(drive: SimDrive, t_s: float, east: float, north: float) -> tuple[float, float]:
    """The vehicle-frame (x, y) of a world point at drive time t_s (the inverse of SimDrive.world_of_vehicle)."""
    return drive.pose.vehicle(t_s, east, north)
