"""Detector boxes: the map's points projected into the image, measured with Talha et al.'s k-means / hull method.

For each box of a DetectionBoxes message: the local map's cells around the road ahead (cell centres at their
mean height, in the vehicle frame at the frame's stamp) are projected into the image with the calibration, the
cells inside the box are measured by ``edge.geometry.fusion_measure.measure_box_points`` (k-means on elevation,
XY clustering, hull depth, area, volume). A measured box next to a geometric candidate confirms it (higher
confidence, method "profile+box"); a box with no geometric support becomes a camera-only candidate, published
as an observation with method "box-kmeans" (when its points measured a hole) or "camera-only" (position: the
road-plane point seen at the box's centre column, a quarter of its height above its bottom edge; no depth).
The view sees the pipeline only through a :class:`BoxContext` (what one message of boxes needs of it).

The k-means split finds two elevation clusters in any set of points: on flat road the map's cells (a few
millimetres of noise, ring-to-ring offsets near the vehicle) split into a "surface" and a "hole" 10-20 mm
apart. A box's points measure a hole only when it is at least ``BOX_REPORT_DEPTH_M`` (22 mm) deep; a shallower
split is flat road as far as the points can tell (k-means on flat road's noise splits 8-9 mm ring offsets into a
~17 mm "hole").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edge.config.schema import CameraConfig
from edge.geometry.errors import GeometryError
from edge.geometry.fusion_measure import FusionMeasurement, measure_box_points
from edge.messages import Array, CameraFrame, Clock, DetectionBoxes, Observation
from services.fusion_pipeline.detect import Candidate, Candidates
from services.fusion_pipeline.egomotion import Odometry, compose, inverse
from services.fusion_pipeline.evidence import FrameBuffer, Projector, best_crop
from services.fusion_pipeline.local_map import LocalMap

VIEW_X_M = (3.0, 25.0)
VIEW_HALF_WIDTH_M = 4.0
SUPPORT_GATE_M = 0.8
BOX_REPORT_DEPTH_M = 0.022


@dataclass(frozen=True)
class BoxContext:
    """What the camera view needs of the pipeline around it to turn one DetectionBoxes message into observations,
    and nothing more: the odometry and the local map to measure the boxes against, the geometric candidates a box
    can confirm, the newest sweep the observations are stated at, and where their sequence numbers come from."""

    odo: Odometry  # read: the pose at the boxes' stamp
    map: LocalMap  # read: the cells in view
    candidates: Candidates  # a box near one confirms it (its box_support counts up)
    pose: tuple[float, float, float]  # odometry pose at the newest sweep: observations are in its vehicle frame
    stamp_ns: int  # that sweep's reference time: the observations' stamp
    sweep_stamp_ns: int | None  # the newest sweep's own stamp
    clock: Clock  # the LiDAR's clock (the observations' stamps are on it)
    source: str
    next_seq: Callable[[], int]  # the next observation seq, shared with the pipeline's geometric observations


@dataclass
class CameraOnly:
    track_id: int
    x: float  # odometry frame
    y: float
    hits: int = 1


def ground_point(proj: Projector, u: float, v: float) -> tuple[float, float] | None:
    """The vehicle-frame road point (z = 0) seen at pixel (u, v), undistortion ignored."""
    ray_opt = np.linalg.inv(proj.k) @ np.array([u, v, 1.0])
    r_vo = proj.r.T  # optical -> vehicle rotation
    d = r_vo @ ray_opt
    c = -r_vo @ proj.t  # camera centre in the vehicle frame
    if d[2] >= -1e-6:
        return None
    s = -c[2] / d[2]
    return float(c[0] + s * d[0]), float(c[1] + s * d[1])


class CameraView:
    def __init__(self, cam: CameraConfig, buffer_s: float = 1.5) -> None:
        self.proj = Projector(cam)
        self.frames = FrameBuffer(buffer_s)
        self.camera_only: list[CameraOnly] = []
        self.boxes_seen = 0
        self.boxes_confirmed = 0
        self._next = 100_000  # camera-only ids apart from the geometric candidates'

    def add_frame(self, msg: CameraFrame, odo: Odometry) -> None:
        self.frames.add(msg, odo)

    def evidence(self, cand: Candidate, odo: Odometry, now_ns: int | None = None) -> tuple[bytes | None, int | None]:
        """(JPEG crop, its frame's stamp) of the candidate's outline, from the frames of the last buffer_s before
        now_ns (default: the newest odometry sample); (None, None) when none shows it."""
        now = now_ns if now_ns is not None else odo.last_ns
        if now is not None:
            self.frames.expire(now)  # a camera that stopped leaves its last frames: they are not evidence later
        jpeg, stamp = best_crop(self.frames.frames, cand.det.outline, self.proj)
        if stamp is not None:
            cand.evidence_stamp_ns = stamp
        return jpeg, stamp

    def on_boxes(self, msg: DetectionBoxes, ctx: BoxContext, mono_ns: int) -> list[Observation]:
        """The camera-only observations of one message's boxes; the boxes near a geometric candidate confirm it."""
        boxes = msg.boxes.to_numpy().reshape(-1, 4)
        if boxes.shape[0] == 0:
            return []
        px, py, pyaw = ctx.odo.pose_at(msg.stamp_ns)
        pose = (float(px[0]), float(py[0]), float(pyaw[0]))
        cells = self._cells(ctx.map, pose)
        uv, front = self.proj.project(cells) if cells.shape[0] else (np.zeros((0, 2)), np.zeros(0, bool))
        out: list[Observation] = []
        for b in boxes:
            self.boxes_seen += 1
            x0, y0, x1, y1 = (float(v) for v in b)
            sel = front & (uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1)
            meas: FusionMeasurement | None = None
            if np.count_nonzero(sel) >= 8:
                try:
                    meas = measure_box_points(cells[sel], surface="plane")
                except GeometryError:
                    meas = None
                if meas is not None and meas.depth_max_m < BOX_REPORT_DEPTH_M:
                    meas = None  # the split of flat road's noise, not a hole
            if meas is not None:
                vx, vy = float(meas.centroid_xy[0]), float(meas.centroid_xy[1])
            else:
                g = ground_point(self.proj, 0.5 * (x0 + x1), y1 - 0.25 * (y1 - y0))
                if g is None:
                    continue
                vx, vy = g
            ox, oy = compose(pose, np.array([vx]), np.array([vy]))
            cand = ctx.candidates.nearest(float(ox[0]), float(oy[0]), SUPPORT_GATE_M)
            if cand is not None:
                cand.box_support += 1
                self.boxes_confirmed += 1
                continue
            out.append(self._camera_only(float(ox[0]), float(oy[0]), meas, msg, ctx, mono_ns))
        return out

    def _cells(self, m: LocalMap, pose: tuple[float, float, float]) -> np.ndarray:
        """Map cells in view (vehicle frame at ``pose``), as points: cell centre and mean height."""
        cx = np.array([VIEW_X_M[0], VIEW_X_M[0], VIEW_X_M[1], VIEW_X_M[1]])
        cy = np.array([-VIEW_HALF_WIDTH_M, VIEW_HALF_WIDTH_M, -VIEW_HALF_WIDTH_M, VIEW_HALF_WIDTH_M])
        ox, oy = compose(pose, cx, cy)
        ix0, iy0 = m.cell_of(float(ox.min()), float(oy.min()))
        ix1, iy1 = m.cell_of(float(ox.max()), float(oy.max()))
        win = m.window(ix0, iy0, ix1 - ix0 + 1, iy1 - iy0 + 1)
        i, j = np.nonzero(win.observed)
        if i.size == 0:
            return np.zeros((0, 3))
        wx = win.x0 + (i + 0.5) * win.step
        wy = win.y0 + (j + 0.5) * win.step
        vx, vy = inverse(pose, wx, wy)
        return np.column_stack([vx, vy, win.mean[i, j]])

    def _camera_only(
        self,
        ox: float,
        oy: float,
        fm: FusionMeasurement | None,
        msg: DetectionBoxes,
        ctx: BoxContext,
        mono_ns: int,
    ) -> Observation:
        near = min(self.camera_only, key=lambda c: float(np.hypot(c.x - ox, c.y - oy)), default=None)
        if near is not None and np.hypot(near.x - ox, near.y - oy) < SUPPORT_GATE_M:
            co = near
            co.hits += 1
        else:
            co = CameraOnly(self._next, ox, oy)
            self._next += 1
            self.camera_only.append(co)
            del self.camera_only[:-100]
        vx, vy = inverse(ctx.pose, np.array([ox]), np.array([oy]))
        return Observation(
            stamp_ns=ctx.stamp_ns,
            recv_mono_ns=mono_ns,
            seq=ctx.next_seq(),
            source=ctx.source,
            clock=ctx.clock,
            pipeline="fusion",
            track_id=co.track_id,
            status="provisional",
            method="box-kmeans" if fm is not None else "camera-only",
            position_m=(float(vx[0]), float(vy[0]), 0.0),
            position_sigma_m=0.3,
            outline_m=Array.from_numpy(np.zeros((0, 2), np.float32)),
            depth_max_m=fm.depth_max_m if fm else None,
            depth_mean_m=fm.depth_mean_m if fm else None,
            area_m2=fm.area_m2 if fm else None,
            volume_m3=fm.volume_hull_m3 if fm else None,
            length_m=fm.length_m if fm else None,
            width_m=fm.width_m if fm else None,
            severity_fhwa=fm.severity_fhwa if fm else None,
            severity_astm=fm.severity_astm if fm else None,
            confidence=0.3 if fm is None else 0.45,
            coverage=0.0,
            newest_sweep_stamp_ns=ctx.sweep_stamp_ns,
            newest_frame_stamp_ns=msg.stamp_ns,
        )
