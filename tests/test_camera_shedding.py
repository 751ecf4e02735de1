"""The camera driver process when it cannot keep up (source-side load shedding) and its frames over shared memory.

A publish slowed on purpose (``publish_delay_s``, a knob for tests) stands for a computer too slow for the
frame rate: the driver must publish the newest frames, count the ones it left out as shed and say so in
health. Shared memory: frames reach a peer that maps them and a peer that has shared memory off alike.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import cv2
import pytest
import tomli_w
import zenoh
from harness import make_config, pothole_cmd
from test_camera_driver import Rig, image_of, rigs  # noqa: F401  (rigs is a fixture)
from test_camera_synth import H, W, frame_image, mark, read_mark, write_sidecar, write_video

from edge import keys
from edge.bus import zenoh_config
from edge.config import load_config
from edge.messages import CameraFrame, decode

FRAMES = 60
PERIOD_NS = 33_333_333
BIG_W, BIG_H = 640, 480  # 900 KiB frames: above the bus's 64 KiB shared-memory threshold


def write_big_video(path: Path, n: int) -> None:
    """The synthetic frames 0..n-1 scaled up to BIG_W x BIG_H (the frame mark scales with them)."""
    tmp = path.with_name(f".tmp-{path.name}")
    writer = cv2.VideoWriter(str(tmp), cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (BIG_W, BIG_H))
    for k in range(n):
        writer.write(cv2.resize(frame_image(k), (BIG_W, BIG_H), interpolation=cv2.INTER_NEAREST))
    writer.release()
    os.replace(tmp, path)


def shedding_config(tmp_path: Path, **cam: Any) -> Path:
    def patch(raw: dict[str, Any]) -> None:
        raw["camera"]["front"].update({"width": W, "height": H, "fps": 30.0, "reconnect_max_s": 0.4, **cam})

    return make_config(tmp_path, patch)


def test_a_publish_too_slow_for_the_frame_rate_sheds_the_oldest_frames_and_says_so(
    tmp_path: Path,
    rigs: list[Rig],  # noqa: F811
) -> None:
    # 30 FPS, but each publish takes 100 ms: at most a third of the frames can go out in time
    cfg = shedding_config(tmp_path, publish_delay_s=0.1, shed_after_s=0.1)
    rig = Rig(tmp_path, cfg)
    rigs.append(rig)
    rig.wait_health(lambda h: h.device_state == "reconnecting")
    write_sidecar(rig.source.with_name("camera.stamps.csv"), [k * PERIOD_NS for k in range(FRAMES)])
    write_video(rig.source, FRAMES, "MJPG")
    shedding = rig.wait_health(lambda h: h.state == "degraded" and h.realtime is not None and h.realtime.shed > 0)
    assert "shedding" in shedding.status and "behind the frame times" in shedding.status
    assert shedding.realtime is not None and "publishing the newest frame only" in shedding.realtime.shedding
    final = rig.wait_health(lambda h: h.device_state == "ended")
    time.sleep(0.5)
    frames = [r.msg for r in rig.frames.drain()]
    assert rig.stop() == 0
    rt = final.realtime
    assert rt is not None and rt.unit == "frames"
    assert rt.received == FRAMES and rt.shed > 0 and rt.published + rt.shed == FRAMES
    assert rt.processed == rt.published and len(frames) == rt.published
    indices = [f.frame_index for f in frames]
    assert indices == sorted(set(indices)) and indices[-1] == FRAMES - 1  # in order, and the newest frame won
    assert max(b - a for a, b in itertools.pairwise(indices)) > 1  # frames were left out between
    assert [f.seq for f in frames] == list(range(len(frames)))
    for f in frames:  # each published frame is the frame its index says (skipped ones were not retrieved)
        assert abs(read_mark(image_of(f)) - mark(f.frame_index)) < 4
    assert "shedding camera=front" in rig.proc.log()


def test_without_the_slow_publish_nothing_is_shed(tmp_path: Path, rigs: list[Rig]) -> None:  # noqa: F811
    cfg = shedding_config(tmp_path, shed_after_s=2.0)  # hiccups of a busy test machine are caught up, not shed
    rig = Rig(tmp_path, cfg)
    rigs.append(rig)
    rig.wait_health(lambda h: h.device_state == "reconnecting")
    write_sidecar(rig.source.with_name("camera.stamps.csv"), [k * PERIOD_NS for k in range(30)])
    write_video(rig.source, 30, "MJPG")
    final = rig.wait_health(
        lambda h: h.device_state == "ended" and h.realtime is not None and h.realtime.received == 30
    )
    frames = rig.take(30)
    assert [f.frame_index for f in frames] == list(range(30))
    assert final.realtime is not None and final.realtime.shed == 0 and final.realtime.shedding == ""
    assert final.state == "ok"
    assert rig.stop() == 0


@pytest.mark.parametrize("driver_shm", [True, False], ids=["driver-shm-on", "driver-shm-off"])
def test_frames_reach_a_peer_with_shared_memory_and_one_without(tmp_path: Path, driver_shm: bool) -> None:
    """The driver with shared memory (the default) or without; one peer maps the frames (shared memory on, the
    payload arrives as a shared-memory buffer exactly when both ends have it) and one peer has it off."""
    cfg_driver = shedding_config(tmp_path, shed_after_s=2.0, width=BIG_W, height=BIG_H)
    raw = load_config(cfg_driver)
    assert raw.bus.shared_memory  # on by default
    text = cfg_driver.read_text()
    on, off = tmp_path / "peer-on.toml", tmp_path / "peer-off.toml"
    on.write_text(text)
    t = tomllib.loads(text)
    t["bus"]["shared_memory"] = False
    off.write_text(tomli_w.dumps(t))
    if not driver_shm:
        cfg_driver.write_text(off.read_text())
    got: dict[str, list[tuple[int, bool, bytes]]] = {"on": [], "off": []}
    lock = threading.Lock()

    def listener(which: str) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                got[which].append((len(got[which]), sample.payload.as_shm() is not None, sample.payload.to_bytes()))

        return on_sample

    sessions = [zenoh.open(zenoh_config(load_config(p), None)) for p in (on, off)]
    key = keys.camera_frame("sim-001", "front")
    subs = [s.declare_subscriber(key, listener(w)) for s, w in zip(sessions, ("on", "off"), strict=True)]
    rig = Rig(tmp_path, cfg_driver)
    try:
        rig.wait_health(lambda h: h.device_state == "reconnecting")
        write_sidecar(rig.source.with_name("camera.stamps.csv"), [k * PERIOD_NS for k in range(20)])
        write_big_video(rig.source, 20)
        rig.wait_health(lambda h: h.device_state == "ended")
        time.sleep(0.5)
        assert rig.stop() == 0
    finally:
        for sub in subs:
            sub.undeclare()
        for s in sessions:
            s.close()
    for which in ("on", "off"):
        frames = [decode(data, CameraFrame) for _, _, data in got[which]]
        assert [f.frame_index for f in frames] == list(range(20)), which
        assert all((f.width, f.height) == (BIG_W, BIG_H) for f in frames)
        assert all(abs(read_mark(image_of(f)) - mark(f.frame_index)) < 4 for f in frames), which
    if driver_shm:  # mapped, not copied over TCP, when both ends have it
        assert all(shm for _, shm, _ in got["on"])
    else:
        assert not any(shm for _, shm, _ in got["on"])
    assert not any(shm for _, shm, _ in got["off"])
    assert f"shared_memory={driver_shm}" in rig.proc.log()


def test_health_of_a_shedding_driver_reaches_pothole_health(tmp_path: Path, rigs: list[Rig]) -> None:  # noqa: F811
    """`pothole health --json` and `--once` show the driver degraded, why, and its counters."""
    cfg = shedding_config(tmp_path, publish_delay_s=0.1, shed_after_s=0.1)
    rig = Rig(tmp_path, cfg)
    rigs.append(rig)
    rig.wait_health(lambda h: h.device_state == "reconnecting")
    write_sidecar(rig.source.with_name("camera.stamps.csv"), [k * PERIOD_NS for k in range(300)])
    write_video(rig.source, 300, "MJPG")  # 10 s of video: shedding all along
    rig.wait_health(lambda h: h.state == "degraded" and h.realtime is not None and h.realtime.shed > 0)
    out = subprocess.run(
        pothole_cmd("health", "--json", "--wait", "2.5", "--config", str(cfg)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    row = json.loads(out.stdout)["processes"]["driver-camera-front"]
    assert row["alive"] and row["state"] == "degraded"
    assert row["reason"].startswith("camera front: shedding:") and "behind the frame times" in row["reason"]
    rt = row["realtime"]
    assert rt["unit"] == "frames" and rt["shed"] > 0 and rt["received"] >= rt["published"] + rt["shed"]
    out = subprocess.run(
        pothole_cmd("health", "--once", "--wait", "2.5", "--config", str(cfg)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    header, *lines = out.stdout.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("driver-camera-front"))
    row = lines[k]
    assert row.split()[1:3] == ["yes", "degraded"]
    assert lines[k + 1].split()[:4] == ["degraded:", "camera", "front:", "shedding:"]

    def cell(name: str, width: int) -> str:  # a right-aligned column, found by its header
        at = header.index(f"{name:>{width}}")
        return row[at : at + width].strip()

    assert int(cell("shed", 6)) > 0 and int(cell("recv", 8)) > int(cell("proc", 8))
    assert cell("drop", 6) == "0" and cell("lag", 7).endswith("s")
    assert rig.stop() == 0
