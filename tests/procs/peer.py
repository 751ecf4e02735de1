"""A real process built on edge.runtime, for the foundation tests.

Usage: python peer.py CONFIG NAME ROLE [options]
  ROLE pub:  publish VehicleSpeed (and, with --frame-bytes N, CameraFrame of N bytes) on the test keys
  ROLE sub:  subscribe to them and print one JSON line per message on stdout
  --hang-after S: the worker stops making progress after S seconds (watchdog test)
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from edge import keys
from edge.config import load_config
from edge.messages import Array, CameraFrame, RealTime, VehicleSpeed
from edge.runtime import Process, run_process


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("name")
    ap.add_argument("role", choices=["pub", "sub", "idle"])
    ap.add_argument("--frame-bytes", type=int, default=0)
    ap.add_argument("--hang-after", type=float, default=None)
    ap.add_argument("--period", type=float, default=0.05)
    a = ap.parse_args()
    cfg = load_config(a.config)
    v = cfg.vehicle.id

    def worker(proc: Process) -> None:
        bus = proc.require_bus()
        t0 = time.monotonic()
        if a.role == "pub":
            speed = bus.publisher(keys.vehicle_speed(v, "test"), VehicleSpeed)
            frame = bus.publisher(keys.camera_frame(v, "test"), CameraFrame, latest=True)
            seq = 0
            while proc.running:
                if a.hang_after is not None and time.monotonic() - t0 > a.hang_after:
                    time.sleep(3600)  # stuck: no more progress, no more watchdog pings
                speed.put(
                    VehicleSpeed(
                        stamp_ns=time.time_ns(),
                        recv_mono_ns=time.monotonic_ns(),
                        seq=seq,
                        source=proc.name,
                        speed_mps=seq * 0.5,
                        yaw_rate_rps=0.01,
                    )
                )
                if a.frame_bytes:
                    h = a.frame_bytes // (640 * 3)
                    img = np.full((h, 640, 3), seq % 256, dtype=np.uint8)
                    frame.put(
                        CameraFrame(
                            stamp_ns=time.time_ns(),
                            recv_mono_ns=time.monotonic_ns(),
                            seq=seq,
                            source=proc.name,
                            width=640,
                            height=h,
                            encoding="bgr8",
                            image=Array.from_numpy(img),
                        )
                    )
                proc.health.output("speed")
                seq += 1
                proc.health.set_realtime(RealTime(unit="speeds", published=seq))
                proc.progress()
                proc.wait(a.period)
            # after the loop (the 1 Hz health publisher has stopped): only the runtime's last message carries it
            proc.health.set_realtime(RealTime(unit="speeds", published=seq, shedding="final"))
        elif a.role == "sub":
            subs = [
                bus.subscribe(keys.vehicle_speed(v, "test"), VehicleSpeed),
                bus.subscribe(keys.camera_frame(v, "test"), CameraFrame, latest=True),
            ]
            while proc.running:
                for s in subs:
                    for item in s.drain():
                        m = item.msg
                        row = {"type": type(m).__name__, "seq": m.seq}
                        if isinstance(m, CameraFrame):
                            img = m.image.to_numpy()
                            row.update(
                                nbytes=m.image.nbytes, uniform=bool((img == img.flat[0]).all()), value=int(img.flat[0])
                            )
                        else:
                            row["speed"] = m.speed_mps
                        sys.stdout.write(json.dumps(row) + "\n")
                        sys.stdout.flush()
                        proc.health.input(type(m).__name__)
                proc.progress()
                proc.wait(0.01)
        else:
            while proc.running:
                if a.hang_after is not None and time.monotonic() - t0 > a.hang_after:
                    time.sleep(3600)
                proc.progress()
                proc.wait(0.05)

    return run_process(a.name, cfg, worker)


if __name__ == "__main__":
    sys.exit(main())
