"""The simulated forward camera: 1280x720 frames of the road, a video OpenCV reads, and its stamp sidecar.

Per pixel: the ray (pinhole intrinsics and mount from the config, the body pose at the frame's time) meets the
road plane analytically; two fixed-point steps on the base height (grade and crown, in the route frame
linearised at the vehicle) and, for pixels near a feature, three more on the full height place it on the
surface. The asphalt texture is a precomputed tileable image fixed in world coordinates (5 mm texels), sampled
with cv2.remap, so optical flow between frames is real. Potholes are darker and shaded by their surface normal;
water is a dark mirror of the sky; lane paint is bright; shadows darken. Gaussian sensor noise (sigma 2 DN).
Written as MJPG in an AVI with ``camera.stamps.csv`` (relative device stamps, drivers/camera_stamps.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from drivers.camera_stamps import SidecarWriter, sidecar_path
from edge.config.schema import CameraConfig
from tools.sim.raycast import cast
from tools.sim.surface import Surface
from tools.sim.vehicle import Trajectory, rpy_matrix

TEXEL_M = 0.005
TILE = 512
MAX_RANGE_M = 80.0
SUN = np.array([0.3, -0.4, 0.87]) / np.linalg.norm([0.3, -0.4, 0.87])
NOISE_DN = 2.0
SKY_BGR = np.array([235.0, 205.0, 175.0])


def asphalt_texture(seed: int) -> np.ndarray:
    """A tileable float32 texture around 1.0 (aggregate grains on several scales)."""
    rng = np.random.default_rng([seed, 0xA5F])
    tex = np.zeros((TILE, TILE))
    f = np.fft.fftfreq(TILE)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    for sigma, amp in ((0.7, 0.18), (2.0, 0.12), (6.0, 0.06)):
        n = np.fft.ifft2(np.fft.fft2(rng.normal(0, 1, (TILE, TILE))) * np.exp(-2 * (np.pi * sigma) ** 2 * f2)).real
        tex += amp * n / max(float(n.std()), 1e-6)  # a periodic blur: the tile wraps seamlessly
    return (1.0 + tex).astype(np.float32)


class CameraSim:
    def __init__(self, surface: Surface, traj: Trajectory, cfg: CameraConfig, seed: int) -> None:
        self.surface = surface
        self.traj = traj
        self.cfg = cfg
        self.seed = seed
        k = cfg.intrinsics
        u, v = np.meshgrid(np.arange(cfg.width, dtype=np.float64), np.arange(cfg.height, dtype=np.float64))
        xo, yo = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        d = np.stack([np.ones_like(xo), -xo, -yo], axis=-1).reshape(-1, 3)  # optical -> camera body (x fwd)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        ex = cfg.extrinsic
        r_ext = rpy_matrix(*(math.radians(a) for a in ex.rpy_deg))
        self.d_body = np.einsum("ij,nj->ni", r_ext, d)
        self.t_ext = np.asarray(ex.xyz_m, dtype=np.float64)
        self.tex = asphalt_texture(seed)
        rng = np.random.default_rng([seed, 0xCA3])
        self.noise = [rng.normal(0, NOISE_DN, (cfg.height, cfg.width)).astype(np.float32) for _ in range(4)]

    def frame_time(self, k: int) -> float:
        return k / self.cfg.fps

    def n_frames(self) -> int:
        return int(self.traj.duration_s * self.cfg.fps)

    def world_points(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, z, pixel index) of the pixels of frame k that see the road within range."""
        pose = self.traj.pose(self.frame_time(k))
        rb = pose.rotation()[0]
        o = np.array([pose.x[0], pose.y[0], pose.z[0]]) + rb @ self.t_ext
        self._surf = surf = self.surface.around(float(o[0]), float(o[1]), MAX_RANGE_M)
        road = surf.road
        dz_all = self.d_body @ rb[2]
        pix = np.flatnonzero(dz_all < -1e-3)
        d = np.einsum("ij,nj->ni", rb, self.d_body[pix])  # (N,3) @ (3,3) is slow in numpy's matmul
        s0 = float(pose.s[0])
        psi = float(road.heading(s0))
        cx, cy = road.point(s0, 0.0)
        c, sn = math.cos(psi), math.sin(psi)
        dz = -d[:, 2]
        z0 = float(road.base_height_st(np.asarray(s0), np.asarray(0.0)))
        r = (o[2] - z0) / dz
        for _ in range(4):
            px, py = o[0] + r * d[:, 0] - cx, o[1] + r * d[:, 1] - cy
            zb = road.base_height_st(s0 + px * c + py * sn, -px * sn + py * c)
            r = (o[2] - zb) / dz
        keep = r < MAX_RANGE_M
        pix, d, dz, r = pix[keep], d[keep], dz[keep], r[keep]
        px, py = o[0] + r * d[:, 0], o[1] + r * d[:, 1]
        near = np.flatnonzero(surf.near_features(px, py, 0.3))
        if near.size:  # occlusion and steep walls: march these rays like the LiDAR's
            rn = cast(surf, np.broadcast_to(o, (near.size, 3)).copy(), d[near], roughness=False)
            rn = np.where(np.isfinite(rn), rn, r[near])
            r[near] = rn
            px[near], py[near] = o[0] + rn * d[near, 0], o[1] + rn * d[near, 1]
        pz = o[2] - r * dz
        self._st = (s0 + (px - cx) * c + (py - cy) * sn, -(px - cx) * sn + (py - cy) * c)
        self._near = near
        return px, py, pz, pix

    def render(self, k: int) -> np.ndarray:
        """Frame k as a BGR uint8 image."""
        cfg = self.cfg
        px, py, _, pix = self.world_points(k)
        surf = self._surf
        h, w = cfg.height, cfg.width
        mx = np.zeros(h * w, np.float32)
        my = np.zeros(h * w, np.float32)
        mx[pix] = np.mod(px / TEXEL_M, TILE)
        my[pix] = np.mod(py / TEXEL_M, TILE)
        tex = cv2.remap(self.tex, mx.reshape(h, w), my.reshape(h, w), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_WRAP).ravel()[pix]  # fmt: skip
        alb, _, water = surf.appearance(px, py, self._st)
        shade = np.ones(px.size)
        near = self._near
        if near.size:
            e = 0.01
            x0, y0 = px[near], py[near]
            fx = (surf.feature_height(x0 + e, y0) - surf.feature_height(x0 - e, y0)) / (2 * e)
            fy = (surf.feature_height(x0, y0 + e) - surf.feature_height(x0, y0 - e)) / (2 * e)
            n = np.stack([-fx, -fy, np.ones_like(fx)], axis=1)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            shade[near] = np.clip(n @ SUN, 0.15, 1.0) / SUN[2]
        gray = 95.0 * alb * shade * np.where(alb > 1.5, 1.0, tex)
        gray = np.where(water, 28.0 + 10.0 * tex, gray)
        img = np.empty((h * w, 3), np.float32)
        img[:] = SKY_BGR
        img[pix] = gray[:, None]
        img[pix[water]] += np.array([12.0, 6.0, 0.0], np.float32)  # a bluish reflection of the sky
        img = img.reshape(h, w, 3) + self.noise[k % 4][:, :, None]
        return np.clip(img, 0, 255).astype(np.uint8)


def render_video(surface: Surface, traj: Trajectory, cfg: CameraConfig, path: Path, seed: int,
                 limit: int | None = None) -> int:  # fmt: skip
    """Write the video and its sidecar; returns the number of frames."""
    cam = CameraSim(surface, traj, cfg, seed)
    n = cam.n_frames() if limit is None else min(limit, cam.n_frames())
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), cfg.fps, (cfg.width, cfg.height))
    if not vw.isOpened():
        raise RuntimeError(f"OpenCV cannot write {path} (MJPG)")
    stamps = SidecarWriter(sidecar_path(path), time="relative", clock="device")
    try:
        for k in range(n):
            vw.write(cam.render(k))
            stamps.write(round(cam.frame_time(k) * 1e9))
    finally:
        vw.release()
        stamps.close()
    return n
