"""The real mono service process on real frames: rendered frames played by the real camera driver process
(a small MJPG video + stamp sidecar), VehicleSpeed and the boxes a detector would give published by the test."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from harness import collect, make_config, start, tool_bus
from mono_frames import drive, frame_at, frame_index
from test_mono_motion import true_box

from drivers.camera_stamps import SidecarWriter, sidecar_path
from edge import keys
from edge.config import load_config
from edge.messages import Array, DetectionBoxes, Observation, VehicleSpeed
from services.mono_pipeline.camera_model import CameraModel

SPACING_S = 1.0  # frames played 1 s apart (a slow CPU keeps up); the speed is scaled to match
MPH = 30.0


def test_service_publishes_observations_from_the_camera_driver(tmp_path: Path) -> None:
    def patch(raw: dict[str, Any]) -> None:
        raw["camera"]["front"]["fps"] = 1.0 / SPACING_S
        raw["detector"]["enabled"] = True  # the test plays the detector's part

    cfgpath = make_config(tmp_path, patch)
    cfg = load_config(cfgpath)
    surf, traj, sim = drive(MPH)
    ks = list(range(frame_index(MPH, 6.0) - 3, frame_index(MPH, 5.2) + 1))
    video = Path(cfg.camera["front"].source)
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (1280, 720))
    stamps = SidecarWriter(sidecar_path(video), time="relative", clock="device")
    for i, k in enumerate(ks):
        vw.write(frame_at(MPH, k, sim))
        stamps.write(round(i * SPACING_S * 1e9))
    vw.release()
    stamps.close()
    cam = CameraModel.from_config(cfg.camera["front"])
    bus = tool_bus(cfgpath)
    v = cfg.vehicle.id
    obs = bus.subscribe(keys.observation(v, "mono"), Observation)
    speed_pub = bus.publisher(keys.vehicle_speed(v, "vehicle"), VehicleSpeed)
    box_pub = bus.publisher(keys.detector_boxes(v, "front"), DetectionBoxes)
    mono = start(tmp_path, "mono", "service", "mono", "--config", str(cfgpath), "--log-level", "DEBUG")
    epoch = time.time_ns() + 4_000_000_000
    stop = threading.Event()
    true_speed = float(traj.pose(ks[0] / 30).speed[0]) / 30.0 / SPACING_S  # metres per frame / s per frame

    boxes = [true_box(cam, traj, k / 30, surf.potholes[0].outline()).astype(np.float32) for k in ks]

    def speeds() -> None:
        seq = 0
        while not stop.wait(0.1):
            if seq % 5 == 0:  # boxes again and again: the first may go out before the service's session is routed
                for i, b in enumerate(boxes):
                    box_pub.put(
                        DetectionBoxes(
                            stamp_ns=epoch + round(i * SPACING_S * 1e9),
                            recv_mono_ns=0,
                            seq=i,
                            source="test",
                            frame_seq=i,
                            width=1280,
                            height=720,
                            boxes=Array.from_numpy(b),
                            scores=Array.from_numpy(np.ones(1, np.float32)),
                            classes=Array.from_numpy(np.zeros(1, np.int32)),
                        )
                    )
            speed_pub.put(
                VehicleSpeed(
                    stamp_ns=time.time_ns(),
                    recv_mono_ns=time.monotonic_ns(),
                    seq=seq,
                    source="test",
                    speed_mps=true_speed,
                    yaw_rate_rps=0.0,
                )
            )
            seq += 1

    th = threading.Thread(target=speeds, daemon=True)
    th.start()
    try:
        time.sleep(2.5)  # the service's session is up and subscribed
        camera = start(
            tmp_path,
            "camera",
            "driver",
            "camera",
            "--name",
            "front",
            "--config",
            str(cfgpath),
            "--epoch-ns",
            str(epoch),
        )
        try:
            got = [r.msg for r in collect(obs, 3, timeout=len(ks) * SPACING_S + 15)]
        finally:
            camera.stop()
    finally:
        stop.set()
        th.join(1)
        rc = mono.stop()  # SIGTERM: the track still open (the pothole is still ahead) goes out final
        tail = [r.msg for r in collect(obs, 20, timeout=2.0)]
        bus.close()
    assert got, f"no observation\nmono log:\n{mono.log()[-3000:]}"
    finals = [x for x in got + tail if x.status == "final"]
    assert len(finals) == 1 and finals[0].track_id == got[0].track_id, f"{[(x.status, x.track_id) for x in got + tail]}"
    assert "mono stopping: 1 open tracks published final" in mono.log()
    o = got[-1]
    assert o.pipeline == "mono" and o.depth_kind == "metric" and o.method == "wireframe-motion"
    assert o.depth_max_m is not None and 0.03 < o.depth_max_m < 0.07
    assert o.newest_frame_stamp_ns is not None and o.newest_frame_stamp_ns >= epoch
    assert o.stamp_ns == o.newest_frame_stamp_ns
    assert 4.0 < o.position_m[0] < 7.5 and -1.5 < o.position_m[1] < 0.0
    assert o.wireframe_nodes is not None and o.wireframe_edges is not None and o.evidence_jpeg
    assert len({x.track_id for x in got}) == 1
    assert rc == 0
