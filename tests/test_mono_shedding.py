"""The camera services' frame ledger (services/shedding.py): what reached a service, what it processed, what it
shed by design or because it was busy, what was lost upstream, and the line that says so."""

from __future__ import annotations

from services.shedding import FrameLedger, one_in

MS = 1_000_000


def test_design_rate_sheds_every_second_frame_and_says_why_without_being_behind() -> None:
    led = FrameLedger()
    for seq in range(30):  # one frame at a time: every second one left out by the rate limit
        led.saw([seq], seq + 1)
        if seq % 2:
            led.shed("paced")
        else:
            led.took(seq * 33 * MS, seq * 33 * MS + 40 * MS)
    rt = led.realtime(30, led.shedding(40.0, "mono.max_fps 15"))
    assert (rt.unit, rt.received, rt.processed, rt.shed, rt.dropped) == ("frames", 30, 15, 15, 0)
    assert rt.shedding == "taking 1 frame in 2 (mono.max_fps 15)"
    assert not led.behind()
    assert abs(rt.lag_s - 0.04) < 1e-9 and abs(rt.lag_max_s - 0.04) < 1e-9


def test_a_busy_service_sheds_overwritten_frames_and_is_behind() -> None:
    led = FrameLedger()
    arrived = 0
    for burst in range(20):  # six frames per cycle: two taken out (the older shed busy), four overwritten
        seqs = [6 * burst + 4, 6 * burst + 5]
        arrived += 6
        led.saw(seqs, arrived)
        led.shed("busy")
        led.took(0, 0)
    rt = led.realtime(arrived, led.shedding(180.0, "mono.max_fps 15"))
    assert led.behind()
    assert rt.received == 120 and rt.processed == 20 and rt.shed == 100 and rt.dropped == 0
    assert rt.received == rt.processed + rt.shed
    assert rt.shedding == "taking 1 frame in 6: 180 ms per frame"


def test_frames_lost_upstream_are_dropped_not_shed() -> None:
    led = FrameLedger()
    led.saw([0], 1)
    led.took(0, 0)
    led.saw([3], 2)  # seq 1 and 2 never arrived (the camera's latest-wins publisher lost them)
    led.took(0, 0)
    led.saw([6, 7], 5)  # of 4 and 5 one arrived (overwritten in the ring), one did not
    led.shed("busy")
    led.took(0, 0)
    rt = led.realtime(5, "")
    assert (rt.received, rt.processed, rt.shed, rt.dropped) == (5, 3, 2, 3)
    assert led.shedding(10.0, "") == "taking 1 frame in 1.7: 10 ms per frame"  # 5 reached, 3 taken


def test_a_restarted_driver_is_no_gap_and_frames_left_waiting_at_the_end_are_shed() -> None:
    led = FrameLedger()
    led.saw([100], 1)
    led.took(0, 0)
    led.saw([0], 2)  # the driver started again at 0
    led.took(0, 0)
    assert led.realtime(2, "").dropped == 0
    end = led.realtime(5, "")  # three more reached the subscription and were never taken out: shed
    assert (end.received, end.processed, end.shed) == (5, 2, 3)
    assert led.shedding(10.0, "") == ""  # everything taken out was processed


def test_one_in() -> None:
    assert [one_in(x) for x in (1.0, 2.0, 2.96, 1.46, 6.04)] == ["1", "2", "3", "1.5", "6"]


def test_frames_left_waiting_at_the_end_do_not_cancel_frames_lost_upstream() -> None:
    led = FrameLedger()
    led.saw([0], 1)
    led.took(0, 0)
    led.saw([2], 2)  # seq 1 never arrived
    led.took(0, 0)
    end = led.realtime(6, "")  # four more reached the subscription after seq 2 and were never taken out
    assert (end.received, end.processed, end.shed, end.dropped) == (6, 2, 4, 1)
