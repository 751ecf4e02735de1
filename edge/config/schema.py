"""The vehicle config: one TOML file describing the whole vehicle, as typed structs.

Every struct forbids unknown keys. Sensor and endpoint fields have no defaults: a config names them or it is
invalid. Tuning values (thresholds, rates) may have defaults, which `pothole config show` prints.
Units are SI (metres, seconds, degrees for angles in the file, as installers measure them).
"""

from __future__ import annotations

from typing import Literal

import msgspec


class Section(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of every config table."""


class Extrinsic(Section):
    """Sensor pose in the vehicle frame (x forward, y left, z up; origin on the ground under the rear axle).

    rpy_deg: roll, pitch, yaw in degrees applied as R = Rz(yaw) Ry(pitch) Rx(roll); pitch positive = nose down.
    """

    xyz_m: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]


class Record(Section):
    """Raw-input recording: files rotate at max_bytes, the oldest deleted beyond max_files."""

    dir: str
    max_bytes: int = 256 * 1024 * 1024
    max_files: int = 20


class VehicleInfo(Section):
    id: str
    description: str = ""


class BusConfig(Section):
    """Zenoh: peer mode, multicast scouting off, every process listening on its own loopback endpoint.

    endpoints maps a process name (e.g. "driver-gps-main") to the endpoint it listens on; every process
    connects to all of them, so any subset of processes finds the others without a router.
    """

    endpoints: dict[str, str]
    shared_memory: bool = True  # Zenoh SHM between processes of this computer (peers without it get copies)
    shm_pool_bytes: int = 64 * 1024 * 1024


class LidarConfig(Section):
    model: Literal["VLP-16", "VLP-32C", "HDL-32E"]
    host: str
    data_port: int
    position_port: int
    sensor_subnet: str
    extrinsic: Extrinsic
    cut_angle_deg: float = 0.0
    rcvbuf_bytes: int = 8 * 1024 * 1024
    min_range_m: float = 0.5
    max_range_m: float = 120.0
    scan_flush_idle_s: float = 0.5  # publish the partial scan when no data packet came for this long
    record: Record | None = None


class Intrinsics(Section):
    """Pinhole camera matrix and OpenCV distortion (k1, k2, p1, p2, k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)


class CameraConfig(Section):
    """source: a V4L2 index ("0") or path (/dev/video0), a GStreamer pipeline ("gst:..."), an RTSP/HTTP URL
    or a video file (a file with a ".stamps.csv" sidecar is paced by it)."""

    source: str
    width: int
    height: int
    fps: float
    intrinsics: Intrinsics
    extrinsic: Extrinsic
    encoding: Literal["bgr8", "jpeg"] = "bgr8"
    jpeg_quality: int = 90
    reconnect_max_s: float = 5.0
    record: Record | None = None
    # sidecar playback (docs/camera.md): the UTC ns a relative sidecar is rebased to when --epoch-ns is not
    # given, and the clock such a rebased stamp is then said to come from ("host" for `sim play`)
    playback_epoch_ns: int | None = None
    playback_clock: Literal["gnss", "host", "device"] = "host"
    record_codec: Literal["MJPG", "FFV1"] = "MJPG"  # FFV1 is lossless (bigger, slower); MJPG is JPEG per frame
    record_queue_frames: int = 8  # frames waiting for the recorder before new ones are dropped (never blocks)
    # a paced source (a file) more than this behind its frame times publishes only its newest due frame and
    # counts the ones left out as shed (latest wins at the source; docs/camera.md)
    shed_after_s: float = 0.25
    publish_delay_s: float = 0.0  # tests only: a sleep after each publish, a computer too slow for the frame rate


class GnssConfig(Section):
    """port: any pyserial URL (/dev/ttyUSB0, socket://host:port, rfc2217://..., a pty path) or gpsd://host:port."""

    port: str
    baudrate: int
    antenna: Extrinsic
    pps: str = ""  # a PPS source (/dev/pps0) or "" when none is wired
    require_checksum: bool = True
    reconnect_max_s: float = 5.0
    record: Record | None = None


class CanTransmit(Section):
    """The bus on which alerts go out to the driver display (only when configured)."""

    interface: str
    channel: str
    bitrate: int
    frame: Literal["car", "j1939"]
    j1939_source_address: int | None = None  # this node's source address; required when frame is "j1939"


class CanConfig(Section):
    interface: str
    channel: str
    bitrate: int
    protocol: Literal["toyota", "j1939"]
    dbc: str  # a path, or "builtin:toyota" / "builtin:j1939" for the DBCs shipped with the project
    listen_only: bool = True
    j1939_source_address: int | None = None
    decimation: int = 1
    slcan_open_delay_s: float = 2.0
    toyota_speed: Literal["SPEED", "WHEEL_SPEEDS"] = "SPEED"  # which Toyota message the published speed comes from
    yaw_max_age_s: float = 0.5  # a yaw rate older than this is not attached to a speed sample
    transmit: CanTransmit | None = None
    reconnect_max_s: float = 5.0
    record: Record | None = None


class DetectorConfig(Section):
    enabled: bool = False
    model: str = ""  # a path to an ONNX file, or "builtin:pothole-det" for the model shipped in edge/data/models
    camera: str = "front"
    input_size: int = 320
    confidence: float = 0.25
    iou: float = 0.45
    every_k: int = 1
    layout: Literal["auto", "yolov8", "yolov5"] = "auto"  # output layout: [1, 4+nc, N] or [1, N, 5+nc]
    threads: int = 0  # onnxruntime intra-op threads (0: onnxruntime's default)
    tiles: int = 0  # extra crops across the road band (0: whole frame only)
    tile_top: float = 0.45  # road band rows, fractions of the frame height
    tile_bottom: float = 0.75


class FusionConfig(Section):
    enabled: bool = True
    lidar: str = "roof"
    camera: str = "front"
    map_length_m: float = 40.0
    cell_m: float = 0.05
    min_depth_m: float = 0.012
    final_x_m: float = 1.5  # a pothole is measured finally once its centre is this close ahead of the rear axle
    provisional_x_m: float = 10.0  # ... and provisionally once it is this close (so the tracker can warn)
    stride_m: float = 2.0  # the bands are examined every this many metres of travel
    half_width_m: float = 3.6  # the road examined each side of the vehicle
    frame_buffer_s: float = 1.5  # frames kept for evidence and boxes
    ground_tolerance_m: float = 0.05  # LiDAR height from the road vs the config: a larger mismatch is a warning
    ground_tolerance_deg: float = 1.0  # ... and pitch/roll
    # a recess returning this many times brighter than the road around it (median LiDAR intensity) is metal, a
    # drain grate or a cover, and not reported; 0 turns the test off (a LiDAR whose intensity is not calibrated)
    metal_brightness: float = 1.6
    # detection runs behind the sweeps when the CPU is short (docs/fusion.md); the map keeps the road of the jobs
    # still to run, up to this much road behind the vehicle: beyond, the oldest jobs are dropped (detection_overrun)
    detection_backlog_m: float = 200.0
    detect_delay_s: float = 0.0  # FOR TESTS ONLY: each detection job sleeps this long (detection slower than sweeps)


class MonoConfig(Section):
    enabled: bool = True
    camera: str = "front"
    depth: Literal["motion", "onnx", "stereo"] = "motion"
    depth_model: str = ""
    # wireframe severity (Suresh Kumar et al.)
    lambda_sigma: float = 1.0
    delta_px: float = 3.0
    alpha_deg: float = 30.0
    w_depth: float = 0.4
    w_variance: float = 0.2
    w_area: float = 0.2
    w_contour: float = 0.2
    eta1: float = 0.33
    eta2: float = 0.66
    depth_ref_m: float = 0.10  # the depth (and depth spread) that fills the score's depth terms
    area_ref_m2: float = 0.5  # the area that fills the score's area term
    region_level: float = 0.35  # the pothole region: Z at least this (the deepest connected part)
    max_roi_px: int = 160  # ROIs larger than this (longest side) are worked on downscaled
    # motion depth (docs/mono.md)
    baseline_m: float = 1.5  # distance driven between the two frames: the earlier frame is chosen by it
    max_baseline_m: float = 4.8  # ... and never further back than this (a 5 FPS camera at 50 mph: 4.5 m)
    max_gap_frames: int = 6  # frames held as possible earlier frames: the newest max_gap_frames + 3
    max_fps: float = 15.0  # frames processed per second at most (0: every frame); the others are shed by design
    flow_patch_px: int = 4  # cv2.DISOpticalFlow patch size and stride on the ROI
    flow_stride_px: int = 2
    # candidates without detector boxes: motion depth on the near road band, coarse
    candidate_near_m: float = 5.0  # the band, metres ahead of the rear axle
    candidate_far_m: float = 12.0
    candidate_half_width_m: float = 2.7
    candidate_scale: float = 0.5
    candidate_min_depth_m: float = 0.015  # accumulated mean depth of a candidate
    candidate_min_size_m: float = 0.15
    candidate_every_k: int = 1  # band search on every k-th processed frame (tracks are measured on every one)
    candidate_min_z: float = 3.5  # accumulated depth over its standard error
    candidate_paint_dn: float = 40.0  # brighter than the local median by this (grey levels): paint, not evidence
    max_rois: int = 3
    min_depth_m: float = 0.012  # a region shallower than this is not reported
    # tracks across frames (one pothole, one track_id)
    gate_m: float = 0.6
    min_hits: int = 2  # measurements of a track before it is published (in at least half its frames)
    max_missed_frames: int = 8
    evidence_jpeg_quality: int = 80
    onnx_output: Literal["depth", "disparity"] = "disparity"  # what the relative-depth model outputs
    onnx_threads: int = 1


class TrackerConfig(Section):
    alert_min_severity: Literal["low", "moderate", "high"] = "moderate"
    alert_horizon_s: float = 8.0
    gate_m: float = 1.5
    repaired_after_passes: int = 3
    alert_min_confidence: float = 0.5  # a "new" alert needs an observation at least this confident
    path_half_width_m: float = 1.5  # "in the driving path": |lateral offset| at most this
    pass_margin_m: float = 1.0  # a track is final once it is this far behind the rear axle ...
    late_observation_s: float = 3.0  # ... and was that for this long (data time): observations that arrive late
    coverage_timeout_s: float = 30.0  # ... and every running pipeline's coverage watermark is past it, unless the
    # watermark lies this far (data time) behind the tracker: that pipeline is no longer waited for (health degraded)
    view_min_x_m: float = 4.0  # the road the sensors see: x in [view_min_x_m, view_max_x_m] ...
    view_max_x_m: float = 15.0
    view_half_width_m: float = 2.5  # ... and |y| at most this
    max_fix_gap_s: float = 1.5  # fixes further apart than this are not interpolated (dead reckoning instead)
    gnss_sigma_m: float = 2.5  # horizontal 1-sigma of a fix that reports no accuracy (h_acc_m / hdop)
    dead_reckoning_drift: float = 0.02  # added 1-sigma per metre travelled without GNSS
    drive_track_period_s: float = 1.0  # one drive-track point per this many seconds


class QueueConfig(Section):
    path: str
    evidence_max_bytes: int = 512 * 1024 * 1024
    max_db_bytes: int = 0  # a hard cap on the database file (PRAGMA max_page_count); 0: only the disk's size
    min_free_disk_bytes: int = 64 * 1024 * 1024  # below this free space, evidence of synced records is shed


class SyncTarget(Section):
    url: str
    batch: int = 500


class SyncConfig(Section):
    targets: list[SyncTarget] = []
    merge_gate_m: float = 1.5


class SimConfig(Section):
    """Where `pothole sim play` creates its pseudo-terminals and files (only the simulated vehicle has this)."""

    run_dir: str


class Config(Section):
    """The whole vehicle."""

    schema: int
    vehicle: VehicleInfo
    bus: BusConfig
    queue: QueueConfig
    lidar: dict[str, LidarConfig] = {}
    camera: dict[str, CameraConfig] = {}
    gnss: dict[str, GnssConfig] = {}
    can: dict[str, CanConfig] = {}
    detector: DetectorConfig = msgspec.field(default_factory=DetectorConfig)
    fusion: FusionConfig = msgspec.field(default_factory=FusionConfig)
    mono: MonoConfig = msgspec.field(default_factory=MonoConfig)
    tracker: TrackerConfig = msgspec.field(default_factory=TrackerConfig)
    sync: SyncConfig = msgspec.field(default_factory=SyncConfig)
    sim: SimConfig | None = None
