"""The real tracker process over a real Zenoh session: observations we publish become alerts and records,
through a 10 s GNSS outage (dead reckoning), and a bad observation is counted, never a crash."""

from __future__ import annotations

import time
from pathlib import Path

from harness import collect, make_config, start, tool_bus, wait_for
from tracker_sim import fix, observation, speed

from edge import keys
from edge.config import load_config
from edge.messages import Alert, GnssFix, Health, Observation, Pothole, VehicleSpeed
from edge.queue import Queue

S = 1_000_000_000
V = 13.4


def test_tracker_process_alerts_and_stores_through_an_outage(tmp_path: Path) -> None:
    cfgpath = make_config(tmp_path)
    cfg = load_config(cfgpath)
    v = cfg.vehicle.id
    proc = start(tmp_path, "tracker", "service", "tracker", "--config", str(cfgpath))
    try:
        with tool_bus(cfgpath) as bus:
            assert wait_for(lambda: bool(bus.alive(keys.liveliness(v, "service-tracker"), 0.3)), 20), proc.log()
            alerts = bus.subscribe(keys.tracker_alert(v), Alert)
            holes = bus.subscribe(keys.tracker_pothole(v), Pothole)
            health = bus.subscribe(keys.health(v, "service-tracker"), Health)
            fix_pub = bus.publisher(keys.gnss_fix(v, "main"), GnssFix)
            spd_pub = bus.publisher(keys.vehicle_speed(v, "vehicle"), VehicleSpeed)
            obs_pub = bus.publisher(keys.observation(v, "fusion"), Observation)
            time.sleep(0.5)
            t0 = time.time_ns() - 20 * S
            dt = 1 / 30
            pothole = (0.2, 160.0)  # reached during the outage (fixes stop at 2 s, resume at 12 s)
            for i in range(int(220 / V / dt)):  # on past it for longer than late_observation_s
                t_s = i * dt
                t = t0 + int(t_s * S)
                north = V * t_s
                if not (2.0 <= t_s < 12.0) and i % 3 == 0:
                    fix_pub.put(fix(t, north, V, i))
                spd_pub.put(speed(t, V, 0.0, i))
                if 4.0 <= pothole[1] - north <= 20.0:  # provisional from afar, final close (the fusion way)
                    status = "final" if pothole[1] - north < 5.0 else "provisional"
                    obs_pub.put(observation(t, north, pothole, seq=i, status=status))
                if i == 10:
                    bad = observation(t, north, pothole, seq=i)
                    obs_pub.put(
                        Observation(
                            **{
                                **{f: getattr(bad, f) for f in bad.__struct_fields__},
                                "position_m": (float("nan"), 0.0, 0.0),
                            }
                        )
                    )
                time.sleep(0.002)
            got = collect(holes, 1, 10)
            assert len(got) == 1 and got[0].msg.status == "stored" and got[0].msg.observations >= 30, proc.log()
            a = collect(alerts, 1, 2)
            assert a and a[0].msg.kind == "new" and a[0].msg.newest_sensor_stamp_ns is not None
            assert 0 < a[0].msg.distance_m <= 20.0 and abs(a[0].msg.lateral_offset_m + 0.2) < 0.05
            assert wait_for(lambda: any("observation_rejected" in h.msg.errors for h in health.drain()), 5)
    finally:
        rc = proc.stop()
    log = proc.log()
    assert rc == 0, log
    assert "stored uuid=" in log and "observation rejected" in log and "position_m" in log
    with Queue(cfg.queue.path, readonly=True) as q:
        assert q.count() == 1
        p = next(q.potholes())
        obs = q.rows("observations", p.uuid)
        assert len(obs) >= 30 and {o["georef"] for o in obs} == {"dead_reckoning"}
        assert p.position_sigma_m > 0.5
        assert q.drive_tracks()  # the surveyed path went in at stop
