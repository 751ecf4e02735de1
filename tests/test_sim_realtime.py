"""tools/sim/realtime.py: how a run's processes kept up, from each one's last Health (RealTime counters), per
drive and over an evaluation; and the demo's "too slow" warning line."""

from __future__ import annotations

from edge.messages import Health, HealthState, RealTime
from tools.sim.realtime import drive_realtime, drive_summary, process_realtime, summarise, sweeps, too_slow_warning


def health(process: str, rt: RealTime | None, state: HealthState = "stopping") -> Health:
    return Health(
        stamp_ns=1,
        recv_mono_ns=1,
        seq=3,
        source=process,
        process=process,
        state=state,
        pid=1,
        uptime_s=3.0,
        realtime=rt,
    )


def run(published: int, received: int, processed: int, dropped: int, mono: bool = True) -> dict[str, Health]:
    last = {
        "driver-velodyne-roof": health("driver-velodyne-roof", RealTime(unit="sweeps", published=published)),
        "service-fusion": health(
            "service-fusion",
            RealTime(unit="sweeps", received=received, processed=processed, dropped=dropped, lag_max_s=2.345),
        ),
        "driver-gps-main": health("driver-gps-main", None),
    }
    if mono:
        last["service-mono"] = health(
            "service-mono", RealTime(unit="frames", received=100, processed=30, shed=70, lag_max_s=0.5), "ok"
        )
    return last


def test_a_process_without_counters_is_null_and_every_started_process_is_listed() -> None:
    last = run(90, 90, 90, 0)
    rt = drive_realtime(["driver-velodyne-roof", "service-fusion", "service-tracker"], last)
    assert set(rt) == {"driver-velodyne-roof", "service-fusion", "service-tracker", "driver-gps-main", "service-mono"}
    assert rt["service-tracker"] is None  # started, never reported
    assert rt["driver-gps-main"] is None  # reported health without counters
    fusion = rt["service-fusion"]
    assert fusion == {
        "unit": "sweeps",
        "received": 90,
        "processed": 90,
        "dropped": 0,
        "shed": 0,
        "published": 0,
        "lag_max_s": 2.345,
        "final": True,
    }
    assert rt["service-mono"] is not None and rt["service-mono"]["final"] is False  # not its stop message
    assert process_realtime(None) is None


def test_a_sweep_published_and_never_processed_is_dropped_wherever_it_was_lost() -> None:
    # nothing lost: 0 means 0
    assert sweeps(drive_realtime([], run(90, 90, 90, 0))) == (90, 0)
    # 5 scans never reached fusion (latest-wins on the way): fusion's own counters show nothing
    assert sweeps(drive_realtime([], run(90, 85, 85, 0))) == (90, 5)
    # 4 overflowed its FIFO and 2 were sequence gaps: fusion counted 6 dropped, and processed 84
    assert sweeps(drive_realtime([], run(90, 88, 84, 6))) == (90, 6)
    # a backlog left unprocessed at stop is lost too
    assert sweeps(drive_realtime([], run(90, 90, 80, 0))) == (90, 10)
    # fusion's own dropped is the floor (e.g. the driver's count came from an earlier message)
    assert sweeps(drive_realtime([], run(80, 90, 85, 7))) == (80, 7)


def test_unknown_counts_stay_unknown_in_every_total() -> None:
    last = run(90, 90, 90, 0, mono=False)
    last["driver-velodyne-roof"] = health("driver-velodyne-roof", None)
    rt = drive_realtime([], last)
    s = drive_summary(rt)
    assert s["sweeps_dropped"] is None and s["sweeps_published"] is None
    assert s["frames_received"] is None and s["frames_processed"] is None
    assert s["lag_max_s"] == 2.345
    known = drive_realtime([], run(90, 88, 84, 6))
    total = summarise([known, rt], cpus=1, confined=True, hog=False)
    assert total["sweeps_dropped"] is None  # one drive's is unknown: the sum is unknown, not 6
    assert total["cpus"] == 1 and total["confined"] is True and total["hog"] is False
    assert total["by_process"]["driver-velodyne-roof"]["drives"] == 1  # reported on one drive of two
    assert total["by_process"]["driver-gps-main"] is None
    assert summarise([], cpus=2, confined=False, hog=False)["sweeps_dropped"] is None


def test_summary_adds_the_drives_up() -> None:
    drives = [drive_realtime([], run(90, 90, 90, 0)), drive_realtime([], run(100, 97, 97, 1))]
    total = summarise(drives, cpus=1, confined=True, hog=True)
    assert (total["sweeps_published"], total["sweeps_dropped"]) == (190, 3)
    assert (total["frames_received"], total["frames_processed"], total["frames_shed"]) == (200, 60, 140)
    assert total["lag_max_s"] == 2.345
    fusion = total["by_process"]["service-fusion"]
    assert (fusion["received"], fusion["processed"], fusion["dropped"], fusion["drives"]) == (187, 187, 1, 2)


def test_the_too_slow_warning_appears_only_when_sweeps_were_dropped() -> None:
    slow = summarise([drive_realtime([], run(224, 118, 118, 0))], cpus=1, confined=True, hog=False)
    line = too_slow_warning(slow)
    assert line is not None and "\n" not in line
    assert line.startswith("this computer was too slow: 106 of 224 LiDAR sweeps dropped")
    assert "fusion lagged its sensors by up to 2.3 s" in line
    assert "mono processed 30 of 100 frames" in line and "1 CPU(s)" in line
    fine = summarise([drive_realtime([], run(224, 224, 224, 0))], cpus=2, confined=False, hog=False)
    assert too_slow_warning(fine) is None
    unknown = summarise([drive_realtime([], {})], cpus=2, confined=False, hog=False)
    assert too_slow_warning(unknown) is None  # no counters: nothing to claim either way
