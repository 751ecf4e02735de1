"""The real mono service process at a low frame rate and when it cannot keep up: frames and speed published by the
test over a real Zenoh bus; observations, the coverage watermark and health (RealTime) read back."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from harness import collect, make_config, start, tool_bus, wait_for
from mono_frames import DEPTH_M, drive, frame_at, frame_index, to_vehicle

from edge import keys
from edge.bus import Bus, Received
from edge.config import load_config
from edge.messages import Array, CameraFrame, Coverage, Health, Observation, VehicleSpeed
from services.mono import PACE_TOLERANCE
from services.mono_pipeline.pipeline import MonoPipeline

EPOCH = 1_800_000_000_000_000_000  # data time of the drive's start


def frame_msg(seq: int, stamp_ns: int, img: np.ndarray, jpeg: bool = False) -> CameraFrame:
    if jpeg:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
        assert ok
        data = np.frombuffer(buf.tobytes(), np.uint8)
    else:
        data = np.ascontiguousarray(img)
    return CameraFrame(
        stamp_ns=stamp_ns,
        recv_mono_ns=time.monotonic_ns(),
        seq=seq,
        source="test",
        width=img.shape[1],
        height=img.shape[0],
        encoding="jpeg" if jpeg else "bgr8",
        image=Array.from_numpy(data),
    )


def speed_msg(seq: int, stamp_ns: int, speed: float, yaw_rate: float) -> VehicleSpeed:
    return VehicleSpeed(
        stamp_ns=stamp_ns,
        recv_mono_ns=time.monotonic_ns(),
        seq=seq,
        source="test",
        speed_mps=speed,
        yaw_rate_rps=yaw_rate,
    )


def ready(mono: Any, health: Any) -> None:
    """The service's worker has declared its subscriptions and the tool hears it (then a margin for routing)."""
    assert wait_for(lambda: "mono running" in mono.log(), 30), mono.log()[-2000:]
    assert health.recv(timeout=20) is not None, mono.log()[-2000:]
    time.sleep(1.0)


def last_health(got: list[Received[Health]]) -> Health:
    assert got, "no health"
    return got[-1].msg


def test_mono_at_5_fps_publishes_the_pothole_and_its_watermark(tmp_path: Path) -> None:
    """mono.max_fps = 5 on a 30 FPS drive: the service takes every fifth or sixth frame (the others are shed by
    design and held, the earlier frame decoded from them), publishes the pothole final where it is, a coverage
    after each frame processed and at stop, and counts every frame."""
    mph = 30.0

    def patch(raw: dict[str, Any]) -> None:
        raw.setdefault("mono", {})["max_fps"] = 5.0

    cfgpath = make_config(tmp_path, patch)
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    surf, traj, sim = drive(mph)
    p = surf.potholes[0]
    bus: Bus = tool_bus(cfgpath)
    frames = bus.publisher(keys.camera_frame(v, "front"), CameraFrame)  # reliable: nothing lost on the way
    speeds = bus.publisher(keys.vehicle_speed(v, "vehicle"), VehicleSpeed)
    obs = bus.subscribe(keys.observation(v, "mono"), Observation, depth=1000)
    cov = bus.subscribe(keys.coverage(v, "mono"), Coverage, depth=1000)
    health = bus.subscribe(keys.health(v, "service-mono"), Health, depth=1000)
    mono = start(tmp_path, "mono", "service", "mono", "--config", str(cfgpath), "--log-level", "DEBUG")
    ks = list(range(frame_index(mph, 13.0), frame_index(mph, 2.0) + 1))
    min_interval = round(PACE_TOLERANCE * 1e9 / 5.0)
    due: list[int] = []
    covs: list[Received[Coverage]] = []
    try:
        ready(mono, health)
        sseq = 0
        for seq, k in enumerate(ks):
            t = k / 30.0
            stamp = EPOCH + round(t * 1e9)
            for dt in (-0.02, 0.0):  # the speed around the frame's stamp, before the frame
                pose = traj.pose(t + dt)
                speeds.put(speed_msg(sseq, stamp + round(dt * 1e9), float(pose.speed[0]), float(pose.yaw_rate[0])))
                sseq += 1
            frames.put(frame_msg(seq, stamp, frame_at(mph, k, sim)))
            if not due or stamp - due[-1] >= min_interval:
                due.append(stamp)  # processed: wait for its watermark (a slow computer keeps up)
                got = collect(cov, 1, 60.0)
                assert got and got[0].msg.stamp_ns == stamp, (got, mono.log()[-3000:])
                covs += got
            else:
                time.sleep(0.02)
        time.sleep(0.5)
    finally:
        rc = mono.stop()
    tail_cov = [r.msg for r in collect(cov, 5, 3.0)]
    observations = [r for r in collect(obs, 100, 2.0)]
    healths = [r for r in collect(health, 1000, 2.0)]
    bus.close()
    assert rc == 0, mono.log()[-3000:]
    # the pothole, final, where it was
    finals = [r for r in observations if r.msg.status == "final"]
    assert len(finals) == 1, ([(r.msg.status, r.msg.track_id) for r in observations], mono.log()[-3000:])
    f = finals[0].msg
    tx, ty = to_vehicle(traj, (f.stamp_ns - EPOCH) / 1e9, p.cx, p.cy)
    assert math.hypot(f.position_m[0] - tx, f.position_m[1] - ty) < 0.4, (f.position_m, tx, ty)
    assert f.depth_max_m is not None and abs(f.depth_max_m - DEPTH_M) < 0.02
    # the watermark: one per frame processed (checked above), the odometry's distance, one more at stop
    assert len(tail_cov) == 1 and tail_cov[0].stamp_ns == EPOCH + round(ks[-1] / 30.0 * 1e9), tail_cov
    assert all(c.msg.pipeline == "mono" and c.msg.source == "service-mono" for c in covs)
    driven = traj.pose((due[-1] - EPOCH) / 1e9).s[0] - traj.pose((due[0] - EPOCH) / 1e9).s[0]
    assert abs((covs[-1].msg.distance_m - covs[0].msg.distance_m) - driven) < 0.02 * driven
    # the final went out before the watermark of the first frame processed after the pothole left the view: that
    # watermark names it (the tracker holds a watermark until the observation it names has come; Zenoh does not
    # keep the order of two keys)
    bottom = MonoPipeline(cfg.mono, cfg.camera["front"]).final_x_m
    left = [c for c in covs if to_vehicle(traj, (c.msg.stamp_ns - EPOCH) / 1e9, p.cx, p.cy)[0] < bottom - 0.3]
    assert left, "the drive ends before the pothole leaves the view"
    assert left[0].msg.last_observation_seq >= finals[0].msg.seq
    # every frame counted: received = processed + shed, shed by design only, nothing dropped
    rt = last_health(healths).realtime
    assert last_health(healths).state == "stopping" and rt is not None
    assert (rt.unit, rt.received, rt.processed, rt.shed, rt.dropped) == (
        "frames",
        len(ks),
        len(due),
        len(ks) - len(due),
        0,
    ), rt
    running = [r.msg for r in healths if r.msg.state != "stopping"]
    assert all(h.state == "ok" for h in running), [(h.state, h.status) for h in running]
    assert any(h.realtime is not None and h.realtime.shedding.endswith("(mono.max_fps 5)") for h in running)
    counts = [re.search(r"frames received (\d+), processed (\d+), skipped (\d+)", h.status) for h in running]
    assert counts and all(c is not None and int(c[1]) == int(c[2]) + int(c[3]) for c in counts), counts
    line = f"frames_received={len(ks)} frames_processed={len(due)} frames_skipped={len(ks) - len(due)}"
    assert line in mono.log(), mono.log()[-2000:]


def test_a_service_that_cannot_keep_up_sheds_says_so_and_counts_every_frame(tmp_path: Path) -> None:
    """Bursts of 20 frames, each arriving faster than one is processed, with one frame of the camera's sequence
    never sent between bursts (lost upstream): the service takes the newest, sheds the rest busy, reports
    `degraded` with what it takes, and its counters add up: received = processed + shed, dropped = the holes."""
    cfgpath = make_config(tmp_path)
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    _, _, sim = drive(30.0)
    img = frame_at(30.0, frame_index(30.0, 8.0), sim)
    bus = tool_bus(cfgpath)
    frames = bus.publisher(keys.camera_frame(v, "front"), CameraFrame)
    health = bus.subscribe(keys.health(v, "service-mono"), Health, depth=1000)
    mono = start(tmp_path, "mono", "service", "mono", "--config", str(cfgpath))
    bursts, per_burst = 8, 20
    jpeg = frame_msg(0, 0, img, jpeg=True).image
    try:
        ready(mono, health)
        seq = 0
        for b in range(bursts):
            for _ in range(per_burst):
                stamp = EPOCH + seq * 33_333_333
                frames.put(
                    CameraFrame(
                        stamp_ns=stamp,
                        recv_mono_ns=time.monotonic_ns(),
                        seq=seq,
                        source="test",
                        width=img.shape[1],
                        height=img.shape[0],
                        encoding="jpeg",
                        image=jpeg,
                    )
                )
                seq += 1
            if b < bursts - 1:
                seq += 1  # a frame the camera published and that never arrived
            time.sleep(0.5)
        time.sleep(1.5)
    finally:
        rc = mono.stop()
    healths = [r.msg for r in collect(health, 1000, 2.0)]
    bus.close()
    assert rc == 0, mono.log()[-3000:]
    degraded = [h for h in healths if h.state == "degraded"]
    assert degraded, [(h.state, h.status) for h in healths]
    assert "cannot keep up with the camera" in degraded[0].status
    assert degraded[0].realtime is not None and degraded[0].realtime.shedding.startswith("taking 1 frame in ")
    assert "ms per frame" in degraded[0].realtime.shedding
    final = healths[-1]
    rt = final.realtime
    assert final.state == "stopping" and rt is not None
    assert rt.received == bursts * per_burst, rt
    assert rt.received == rt.processed + rt.shed, rt
    # the holes: exactly counted when the service takes frames one at a time (tests/test_mono_shedding.py); a
    # service this far behind takes several out at once and cannot always tell a hole from a replaced frame
    assert rt.dropped <= bursts - 1, rt
    assert bursts <= rt.processed < rt.received / 2, rt
