"""Benchmark: sensor stamp -> driver alert latency through the real tracker process.

Observations are published with newest_sweep_stamp_ns = the wall time of publishing (the sensor stamp the
fusion service would pass on); latency = wall time when the Alert arrives here - that stamp. Baseline: a raw
Zenoh round trip of the same Observation through an echo session (two hops, as obs -> tracker -> alert).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

from edge import keys
from edge.bus import Bus
from edge.config import load_config, shipped_config_path
from edge.messages import Alert, Array, GnssFix, Observation, VehicleSpeed
from tools.bench.registry import BenchReport, register, stats
from tools.net import free_port

N = 60


def _obs(seq: int, x: float) -> Observation:
    now = time.time_ns()
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    outline = np.stack([x + 0.2 * np.cos(ang), 0.2 * np.sin(ang)], axis=1).astype(np.float32)
    return Observation(
        stamp_ns=now,
        recv_mono_ns=time.monotonic_ns(),
        seq=seq,
        source="bench",
        clock="host",
        pipeline="fusion",
        track_id=seq,
        status="provisional",
        method="profile",
        position_m=(x, 0.0, 0.0),
        position_sigma_m=0.05,
        outline_m=Array.from_numpy(outline),
        depth_max_m=0.06,
        width_m=0.4,
        length_m=0.4,
        confidence=0.9,
        coverage=0.8,
        newest_sweep_stamp_ns=now,
    )


@register("tracker.alert_latency")
def alert_latency() -> BenchReport:
    tmp = Path(tempfile.mkdtemp(prefix="bench-tracker-"))
    raw = tomllib.loads(shipped_config_path().read_text())
    for name in raw["bus"]["endpoints"]:
        raw["bus"]["endpoints"][name] = f"tcp/127.0.0.1:{free_port()}"
    raw["queue"]["path"] = str(tmp / "queue.sqlite")
    raw["sim"]["run_dir"] = str(tmp)
    import tomli_w

    cfgpath = tmp / "vehicle.toml"
    cfgpath.write_text(tomli_w.dumps(raw))
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    proc = subprocess.Popen(
        [sys.executable, "-m", "edge", "service", "tracker", "--config", str(cfgpath), "--log-level", "WARNING"],
        stderr=subprocess.DEVNULL,
    )
    measured: list[float] = []
    baseline: list[float] = []
    try:
        # the echo session listens on service-fusion's endpoint (no fusion runs here) so the tool session reaches it
        with Bus(cfg, None) as bus, Bus(cfg, "service-fusion") as echo_bus:
            deadline = time.monotonic() + 30
            while not bus.alive(keys.liveliness(v, "service-tracker"), 0.3) and time.monotonic() < deadline:
                time.sleep(0.1)
            alerts = bus.subscribe(keys.tracker_alert(v), Alert)
            fix_pub = bus.publisher(keys.gnss_fix(v, "main"), GnssFix)
            spd_pub = bus.publisher(keys.vehicle_speed(v, "vehicle"), VehicleSpeed)
            obs_pub = bus.publisher(keys.observation(v, "fusion"), Observation)
            time.sleep(0.5)
            t = time.time_ns()
            fix_pub.put(
                GnssFix(
                    stamp_ns=t,
                    recv_mono_ns=0,
                    seq=0,
                    source="bench",
                    utc_ns=t,
                    valid=True,
                    mode=3,
                    quality="gps",
                    lat_deg=52.0,
                    lon_deg=13.0,
                    speed_mps=0.0,
                    course_deg=0.0,
                )
            )
            spd_pub.put(VehicleSpeed(stamp_ns=t, recv_mono_ns=0, seq=0, source="bench", speed_mps=0.0))
            time.sleep(0.3)
            for i in range(N):  # a new pothole each time (distinct track ids, 3 m apart), each alerts once
                o = _obs(i, 5.0 + 3.0 * i)
                obs_pub.put(o)
                r = alerts.recv(timeout=2.0)
                if r is not None and r.msg.newest_sensor_stamp_ns is not None:
                    measured.append((time.time_ns() - r.msg.newest_sensor_stamp_ns) / 1e9)
                time.sleep(0.02)
            # baseline: the same message through an echo session and back
            ping_key, pong_key = f"pothole/v1/{v}/bench/ping/obs", f"pothole/v1/{v}/bench/pong/obs"
            ping_sub = echo_bus.subscribe(ping_key, Observation)
            pong_pub = echo_bus.publisher(pong_key, Observation)
            stop = threading.Event()

            def echo() -> None:
                while not stop.is_set():
                    r2 = ping_sub.recv(timeout=0.1)
                    if r2 is not None:
                        pong_pub.put(r2.msg)

            th = threading.Thread(target=echo, daemon=True)
            th.start()
            pong = bus.subscribe(pong_key, Observation)
            ping = bus.publisher(ping_key, Observation)
            time.sleep(0.5)
            for i in range(N):
                o = _obs(i, 5.0)
                ping.put(o)
                r3 = pong.recv(timeout=2.0)
                if r3 is not None and r3.msg.newest_sweep_stamp_ns is not None:
                    baseline.append((time.time_ns() - r3.msg.newest_sweep_stamp_ns) / 1e9)
                time.sleep(0.02)
            stop.set()
            th.join(1)
    finally:
        proc.terminate()
        proc.wait(10)
    if not measured or not baseline:
        raise RuntimeError(f"no alerts came back (alerts {len(measured)}, echoes {len(baseline)})")
    m = stats(measured)
    return BenchReport(
        name="tracker.alert_latency",
        what="newest sensor stamp -> Alert received on Zenoh, through the real tracker process",
        measured=m,
        baseline_name="raw Zenoh round trip of an Observation through an echo session",
        baseline=stats(baseline),
        figures={"alerts": len(measured), "sent": N, "p95_target_s": 0.150, "p50_s": m.median, "p95_s": m.p95},
    )
