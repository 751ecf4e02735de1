"""Messages published by the analysis services: detector boxes and pothole observations."""

from __future__ import annotations

from typing import Literal

from edge.messages.base import Array, Message


class DetectionBoxes(Message, tag="DetectionBoxes"):
    """Detector output for one frame; stamp_ns and frame_seq are the frame's.

    boxes: (K, 4) float32 x1, y1, x2, y2 in frame pixels; scores: (K,) float32; classes: (K,) int32.
    """

    frame_seq: int
    width: int
    height: int
    boxes: Array
    scores: Array
    classes: Array
    model: str = ""
    skipped_frames: int = 0


class Observation(Message, tag="Observation"):
    """One pipeline's view of one pothole at stamp_ns, in the vehicle frame (x forward, y left, z up)."""

    pipeline: Literal["fusion", "mono"]
    track_id: int  # the pipeline's own id for this candidate (stable across its provisional/final updates)
    status: Literal["provisional", "final"]
    method: str  # e.g. "profile", "profile+box", "box-kmeans", "camera-only", "wireframe-motion"
    position_m: tuple[float, float, float]
    position_sigma_m: float
    outline_m: Array  # (K, 2) float32 vehicle-frame x, y
    depth_kind: Literal["metric", "relative"] = "metric"
    depth_max_m: float | None = None
    depth_mean_m: float | None = None
    area_m2: float | None = None
    volume_m3: float | None = None
    length_m: float | None = None
    width_m: float | None = None
    severity_fhwa: str | None = None
    severity_astm: str | None = None
    score: float | None = None
    score_class: str | None = None
    confidence: float = 0.0
    coverage: float = 0.0
    evidence_jpeg: bytes | None = None
    wireframe_nodes: Array | None = None  # (V, 2) float32 pixels
    wireframe_edges: Array | None = None  # (E, 2) int32 node indices
    newest_sweep_stamp_ns: int | None = None
    newest_frame_stamp_ns: int | None = None


class Coverage(Message, tag="Coverage"):
    """How far along the road a pipeline has finished looking (a watermark in data time).

    Every pothole the vehicle had passed by ``stamp_ns`` has had its final observation published before this
    message (``last_observation_seq`` names the newest: the tracker applies the watermark once it has received it), or
    never will have one. The tracker closes a track, and decides a known pothole "not seen", only behind every
    running pipeline's watermark, so a pipeline that runs late delays its records instead of splitting them.
    ``distance_m`` is the pipeline's odometry travel at ``stamp_ns``; ``behind_s`` how far the watermark lags the
    newest input the pipeline holds (data time): its backlog.
    """

    pipeline: Literal["fusion", "mono"]
    distance_m: float = 0.0
    behind_s: float = 0.0
    # the header seq of the newest observation the pipeline had published when it sent this (-1: none): Zenoh
    # keeps the order of one publisher's messages, not of two keys', so the tracker holds a watermark until it
    # has received that observation (or a later one)
    last_observation_seq: int = -1
