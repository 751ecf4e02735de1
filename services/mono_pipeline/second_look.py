"""A second look at a pothole measured once: its outline measured again in another frame held.

A track is published once measured ``min_hits`` (2) times, so that a flow spike (seen in one frame pair, not
again at the same place on the road) is never reported. At a low frame rate a pothole is in range for one
processed frame or two: the band search finds it at 5-8 m, and the next frame processed sees it below the
image. So before a track measured once is dropped (it left the view, or was not measured again), it is
measured in one more frame held (a processed one, or the earlier frame of one), paired with that frame's own
earlier frame: where the pothole was then follows from the odometry, its box from its outline. Of the frames
held that are another view (at least LOOK_MIN_FRACTION x baseline_m from the frame that measured it) and see
the pothole in range (LOOK_NEAR_MARGIN_M above the bottom of the image, at most LOOK_MAX_X_M ahead), the one
that sees it nearest wins. What it measures counts as one more hit when it lands on the same pothole (the
tracks' own test); the track's measures stay those of the frames it was tracked in. Pure: frames, odometry and
camera in.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from edge.config.schema import MonoConfig
from services.mono_pipeline.analyse import Measurement, analyse
from services.mono_pipeline.camera_model import CameraModel
from services.mono_pipeline.depth_source import DepthError, DepthSource, FramePair
from services.mono_pipeline.earlier import choose_earlier
from services.mono_pipeline.odometry import Odometry
from services.mono_pipeline.roi import clip_box

LOOK_MIN_FRACTION = 0.4  # another view: at least this fraction of baseline_m from the frame that measured it
LOOK_MAX_X_M = 9.0  # the pothole no further ahead than this (motion depth measures out to about 8 m)
LOOK_NEAR_MARGIN_M = 0.5  # ... and at least this far beyond the bottom of the image (its near part seen too)
BOX_GROWTH = 1.4  # the outline grown by this about its centre, as the tracks' own boxes are ...
LOOK_MIN_SIZE_M = 0.7  # ... and to at least this across on the road


def second_look(
    outline_m: np.ndarray,
    stamp_ns: int,
    measured_ns: int,
    frames: Sequence[tuple[int, np.ndarray]],
    odo: Odometry,
    cam: CameraModel,
    source: DepthSource,
    cfg: MonoConfig,
    bottom_x_m: float,
) -> Measurement | None:
    """The pothole whose outline is ``outline_m`` (vehicle frame at ``stamp_ns``; measured in the frame at
    ``measured_ns``) measured in another frame of ``frames`` (stamp, grey), returned in the vehicle frame at
    ``stamp_ns``; None when no held frame fits or nothing is measured there. One analysis at most."""
    ol = np.asarray(outline_m, np.float64)
    if ol.shape[0] < 3:
        return None
    c = ol.mean(axis=0)
    # the outline grown about its centre, and never less than LOOK_MIN_SIZE_M across: a pothole measured once far
    # away may be known by its far wall alone
    half = np.maximum(0.5 * BOX_GROWTH * (ol.max(axis=0) - ol.min(axis=0)), 0.5 * LOOK_MIN_SIZE_M)
    corners = c + half * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    grown = np.column_stack([corners, np.zeros(4)])
    held = dict(frames)
    best: tuple[float, int, np.ndarray] | None = None
    for s in held:
        if s >= stamp_ns:
            continue
        apart = odo.motion(min(s, measured_ns), max(s, measured_ns))
        mo = odo.motion(s, stamp_ns)
        if apart is None or mo is None or apart.distance < LOOK_MIN_FRACTION * cfg.baseline_m:
            continue
        then = mo.to_earlier(grown)
        x = float(then[:, 0].mean())
        if not bottom_x_m + LOOK_NEAR_MARGIN_M <= x <= LOOK_MAX_X_M:
            continue
        if best is None or x < best[0]:
            best = (x, s, then)
    if best is None:
        return None
    _, s, then = best
    e = choose_earlier(s, [x for x in held if x < s], odo, cfg.baseline_m, cfg.max_baseline_m)
    uv = cam.project(then)
    if e is None or not np.all(np.isfinite(uv)):
        return None
    box = clip_box((uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()), cam.width, cam.height)
    pair = FramePair(held[s], s, held[e], e, odo.motion(e, s))
    mo = odo.motion(s, stamp_ns)
    if box is None or pair.motion is None or mo is None:
        return None
    try:
        got = analyse(source.patch(pair, box), cam, cfg, s, e, box, None)
    except DepthError:
        return None
    if got is None:
        return None
    now = mo.to_current(np.column_stack([got.outline_m, np.zeros(len(got.outline_m))]))[:, :2]
    pos = mo.to_current(np.array([[got.position_m[0], got.position_m[1], 0.0]]))[0]
    return dataclasses.replace(got, position_m=(float(pos[0]), float(pos[1])), outline_m=now)
