"""Checks across a typed config: names that must refer to something, ranges, process endpoints."""

from __future__ import annotations

import ipaddress
from urllib.parse import parse_qsl, urlsplit

from edge.config.schema import Config
from edge.config.validate import Problem
from edge.processes import process_names


def _port(value: int, key: str, out: list[Problem]) -> None:
    if not 1 <= value <= 65535:
        out.append(Problem(key, f"port {value} is outside 1..65535"))


def _positive(value: float, key: str, out: list[Problem]) -> None:
    if not value > 0:
        out.append(Problem(key, f"must be > 0, got {value}"))


def check_semantics(cfg: Config) -> list[Problem]:
    out: list[Problem] = []
    if cfg.schema != 1:
        out.append(Problem("schema", f"unsupported config schema {cfg.schema} (this software reads 1)"))
    if not cfg.vehicle.id or "/" in cfg.vehicle.id or "*" in cfg.vehicle.id:
        out.append(Problem("vehicle.id", "must be a non-empty name without '/' or '*' (it is part of key expressions)"))
    for proc in process_names(cfg):
        if proc not in cfg.bus.endpoints:
            out.append(Problem(f"bus.endpoints.{proc}", "missing: every process needs its own listen endpoint"))
    seen: dict[str, str] = {}
    for proc, ep in cfg.bus.endpoints.items():
        if not ep.startswith(("tcp/", "udp/", "unixsock-stream/", "tls/", "quic/")):
            out.append(Problem(f"bus.endpoints.{proc}", f"not a Zenoh endpoint: {ep!r} (e.g. tcp/127.0.0.1:7451)"))
        if ep in seen:
            out.append(Problem(f"bus.endpoints.{proc}", f"same endpoint as {seen[ep]}: {ep}"))
        seen[ep] = proc
    for name, lidar in cfg.lidar.items():
        _port(lidar.data_port, f"lidar.{name}.data_port", out)
        _port(lidar.position_port, f"lidar.{name}.position_port", out)
        try:
            ipaddress.ip_network(lidar.sensor_subnet, strict=False)
        except ValueError:
            out.append(Problem(f"lidar.{name}.sensor_subnet", f"not an IP network: {lidar.sensor_subnet!r}"))
        if not 0 <= lidar.cut_angle_deg < 360:
            out.append(Problem(f"lidar.{name}.cut_angle_deg", "must be in [0, 360)"))
    for name, cam in cfg.camera.items():
        _positive(cam.width, f"camera.{name}.width", out)
        _positive(cam.height, f"camera.{name}.height", out)
        _positive(cam.fps, f"camera.{name}.fps", out)
        _positive(cam.intrinsics.fx, f"camera.{name}.intrinsics.fx", out)
        _positive(cam.intrinsics.fy, f"camera.{name}.intrinsics.fy", out)
        if not 1 <= cam.jpeg_quality <= 100:
            out.append(Problem(f"camera.{name}.jpeg_quality", "must be in 1..100"))
        _positive(cam.reconnect_max_s, f"camera.{name}.reconnect_max_s", out)
        _positive(cam.shed_after_s, f"camera.{name}.shed_after_s", out)
        if cam.publish_delay_s < 0:
            out.append(Problem(f"camera.{name}.publish_delay_s", "must be >= 0"))
        if cam.record_queue_frames < 1:
            out.append(Problem(f"camera.{name}.record_queue_frames", "must be >= 1"))
    for name, g in cfg.gnss.items():
        _positive(g.baudrate, f"gnss.{name}.baudrate", out)
    for name, c in cfg.can.items():
        _positive(c.bitrate, f"can.{name}.bitrate", out)
        if c.decimation < 1:
            out.append(Problem(f"can.{name}.decimation", "must be >= 1"))
        if c.protocol == "j1939" and c.j1939_source_address is None:
            out.append(Problem(f"can.{name}.j1939_source_address", "required when protocol is j1939"))
        if c.j1939_source_address is not None and not 0 <= c.j1939_source_address <= 253:
            out.append(Problem(f"can.{name}.j1939_source_address", "must be in 0..253"))
        if c.transmit is not None and c.transmit.frame == "j1939":
            sa = c.transmit.j1939_source_address
            if sa is None or not 0 <= sa <= 253:
                out.append(Problem(f"can.{name}.transmit.j1939_source_address", "required (0..253) for j1939 frames"))
        if c.transmit is not None and (c.transmit.interface, c.transmit.channel) == (c.interface, c.channel):
            out.append(Problem(f"can.{name}.transmit.channel", "must be another bus than the one read (listen-only)"))
    if cfg.detector.enabled:
        if not cfg.detector.model:
            out.append(Problem("detector.model", "required when detector.enabled is true"))
        if cfg.detector.camera not in cfg.camera:
            out.append(Problem("detector.camera", f"no camera named {cfg.detector.camera!r}"))
    if cfg.detector.every_k < 1:
        out.append(Problem("detector.every_k", f"must be >= 1, got {cfg.detector.every_k}"))
    if not 0.0 <= cfg.detector.tile_top < cfg.detector.tile_bottom <= 1.0:
        out.append(Problem("detector.tile_top", "need 0 <= tile_top < tile_bottom <= 1"))
    if cfg.fusion.enabled:
        if cfg.fusion.lidar not in cfg.lidar:
            out.append(Problem("fusion.lidar", f"no lidar named {cfg.fusion.lidar!r}"))
        if cfg.fusion.camera and cfg.fusion.camera not in cfg.camera:
            out.append(Problem("fusion.camera", f"no camera named {cfg.fusion.camera!r}"))
        if cfg.fusion.metal_brightness != 0 and not cfg.fusion.metal_brightness > 1.0:
            out.append(
                Problem(
                    "fusion.metal_brightness",
                    f"{cfg.fusion.metal_brightness} must be 0 (off) or above 1 (brighter than the road)",
                )
            )
        if not cfg.fusion.detection_backlog_m >= 10.0:  # docs/fusion.md: a few strides of road at least
            out.append(
                Problem("fusion.detection_backlog_m", f"{cfg.fusion.detection_backlog_m} must be at least 10 (metres)")
            )
        if not cfg.fusion.detect_delay_s >= 0:
            out.append(
                Problem("fusion.detect_delay_s", f"{cfg.fusion.detect_delay_s} must be >= 0 (seconds; tests only)")
            )
    if cfg.mono.enabled:
        if cfg.mono.camera not in cfg.camera:
            out.append(Problem("mono.camera", f"no camera named {cfg.mono.camera!r}"))
        weights = cfg.mono.w_depth + cfg.mono.w_variance + cfg.mono.w_area + cfg.mono.w_contour
        if abs(weights - 1.0) > 1e-6:
            out.append(Problem("mono.w_depth", f"the four severity weights must sum to 1, they sum to {weights:g}"))
        if not 0 < cfg.mono.eta1 < cfg.mono.eta2:
            out.append(Problem("mono.eta1", "thresholds must satisfy 0 < eta1 < eta2"))
        if cfg.mono.depth == "onnx" and not cfg.mono.depth_model:
            out.append(Problem("mono.depth_model", "required when mono.depth is 'onnx'"))
        if not 0 < cfg.mono.baseline_m < cfg.mono.max_baseline_m:
            out.append(Problem("mono.max_baseline_m", f"must exceed mono.baseline_m > 0 ({cfg.mono.baseline_m:g} m)"))
        if not cfg.mono.max_fps >= 0:
            out.append(Problem("mono.max_fps", f"must be >= 0 (0: every frame), got {cfg.mono.max_fps:g}"))
    trk = cfg.tracker  # docs/queue.md: a pass is decided after late_observation_s and behind the coverage
    if not trk.late_observation_s >= 0:
        out.append(Problem("tracker.late_observation_s", f"must be >= 0, got {trk.late_observation_s}"))
    if not trk.coverage_timeout_s > trk.late_observation_s:
        out.append(
            Problem(
                "tracker.coverage_timeout_s",
                f"{trk.coverage_timeout_s} must be above tracker.late_observation_s ({trk.late_observation_s}): "
                "a pipeline's watermark is waited for at most this long (data time)",
            )
        )
    for i, target in enumerate(cfg.sync.targets):  # docs/sync.md; the URL is the outbox key of the target
        url = target.url
        if url.startswith(("postgresql://", "postgres://")):
            parts = urlsplit(url)
            if parts.password or "password" in dict(parse_qsl(parts.query)):
                out.append(
                    Problem(f"sync.targets[{i}].url", "holds a password: use PGPASSFILE, ~/.pgpass or PGPASSWORD")
                )
        elif not (url == "file" or (url.startswith("file:") and url.lower().endswith((".gpkg", ".geojson", ".json")))):
            out.append(
                Problem(
                    f"sync.targets[{i}].url",
                    f"not a sync target: {url!r} (postgresql://..., file:PATH.gpkg, file:PATH.geojson or file)",
                )
            )
        if target.batch < 1:
            out.append(Problem(f"sync.targets[{i}].batch", f"must be >= 1, got {target.batch}"))
    return out
