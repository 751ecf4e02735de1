"""Benchmarks of the Velodyne driver: decode+publish throughput, CPU share at HDL-32E dual rate, loss-free UDP rate.

Input: one second of HDL-32E dual-return packets (3,617 packets) from the encoder, a 10 Hz sweep of random
ranges. The baseline of each figure is velodyne-decoder's bare StreamDecoder loop over the same packets, or the
HDL-32E dual packet rate itself.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from drivers.velodyne import VelodyneDriver, bus_outputs, open_udp, receive_once
from drivers.velodyne_decode import reference_config
from drivers.velodyne_encode import Firings, encode_sweep
from drivers.velodyne_models import model
from edge.bus import Bus
from edge.config import load_config, shipped_config_path
from edge.config.schema import Extrinsic, LidarConfig
from edge.health import HealthTracker
from edge.messages import LidarScan
from tools.bench.registry import BenchReport, constant, register, stats

HDL32E_DUAL_PPS = 3617


def hdl32e_dual_second(seed: int = 0) -> list[bytes]:
    m = model("HDL-32E")
    n = HDL32E_DUAL_PPS * m.firings_per_packet("dual")
    rng = np.random.default_rng(seed)
    t = 1_000_000.0 + np.arange(n) * m.sequence_us
    az = 360.0 * 10.0 * (t - t[0]) * 1e-6
    r1 = rng.uniform(1.0, 80.0, (n, 32))
    r2 = np.where(rng.random((n, 32)) < 0.7, r1, rng.uniform(1.0, 80.0, (n, 32)))
    i1 = rng.integers(0, 256, (n, 32))
    return encode_sweep("HDL-32E", "dual", Firings(az, t, r1, i1, r2, i1))


def _lidar(port: int = 2368) -> LidarConfig:
    return LidarConfig(
        model="HDL-32E",
        host="127.0.0.1",
        data_port=port,
        position_port=port + 1,
        sensor_subnet="127.0.0.0/8",
        extrinsic=Extrinsic(xyz_m=(0.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0)),
    )


def _driver_pass(drv: VelodyneDriver, packets: list[bytes]) -> float:
    """CPU seconds for the driver's per-packet path (checks, gaps, decode, build and publish scans)."""
    src = ("127.0.0.1", 2368)
    c0 = time.process_time()
    for p in packets:
        drv.on_data(p, src, time.time(), time.monotonic_ns())
    return time.process_time() - c0


def _bare_pass(packets: list[bytes]) -> float:
    import velodyne_decoder as vd

    dec = vd.StreamDecoder(reference_config("HDL-32E", 0.0, 0.5, 120.0))
    c0 = time.process_time()
    for k, p in enumerate(packets):
        dec.decode(k * 0.000276, p)
    return time.process_time() - c0


@register("velodyne.decode_publish")
def bench_decode_publish() -> BenchReport:
    packets = hdl32e_dual_second()
    cfg = load_config(shipped_config_path())
    with Bus(cfg, None) as bus:
        drv = VelodyneDriver("bench", _lidar(), "bench-velodyne", HealthTracker(), *bus_outputs(bus, "bench"))
        _driver_pass(drv, packets[:500])
        measured = [_driver_pass(drv, packets) / len(packets) for _ in range(5)]
    baseline = [_bare_pass(packets) / len(packets) for _ in range(5)]
    m, b = stats(measured), stats(baseline)
    return BenchReport(
        name="velodyne.decode_publish",
        what="CPU seconds per HDL-32E dual packet through the driver's check+decode+publish path",
        measured=m,
        baseline_name="velodyne-decoder StreamDecoder.decode bare loop, same packets",
        baseline=b,
        figures={
            "driver_packets_per_s_one_core": round(1.0 / m.median),
            "bare_decoder_packets_per_s": round(1.0 / b.median),
            "cpu_share_at_3617_pps": round(m.median * HDL32E_DUAL_PPS, 4),
            "scans_published_per_pass": 10,
        },
    )


def _udp_trial(packets: list[bytes], rate: float) -> tuple[int, int, float]:
    """Send ``packets`` at ``rate`` per second over loopback into the driver's receive loop; (sent, decoded, cpu)."""
    rx = open_udp("127.0.0.1", 0, 8 * 1024 * 1024)
    port = rx.getsockname()[1]
    scans: list[LidarScan] = []  # no bus: the scans are kept here
    drv = VelodyneDriver("bench", _lidar(port), "bench-velodyne", HealthTracker(), scans.append, lambda msg: None)
    health = HealthTracker()
    done = threading.Event()

    def send() -> None:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        t0 = time.perf_counter()
        for k, p in enumerate(packets):
            due = t0 + k / rate
            while (wait := due - time.perf_counter()) > 0:
                if wait > 0.0002:
                    time.sleep(min(wait, 0.001))
            tx.sendto(p, ("127.0.0.1", port))
        tx.close()
        done.set()

    th = threading.Thread(target=send, daemon=True)
    c0 = time.thread_time()
    th.start()
    pos_rx = open_udp("127.0.0.1", 0, 65536)
    idle_since = None
    while True:
        before = drv.c.data
        receive_once(drv, rx, pos_rx, health)
        if drv.c.data != before:
            idle_since = None
        elif done.is_set():
            idle_since = idle_since or time.monotonic()
            if time.monotonic() - idle_since > 0.3:
                break
    pos_rx.close()
    cpu = time.thread_time() - c0
    th.join()
    rx.close()
    return len(packets), drv.c.data, cpu


@register("velodyne.udp_loss_free_rate")
def bench_udp_loss_free_rate() -> BenchReport:
    packets = hdl32e_dual_second()
    best = 0.0
    trials: dict[str, int] = {}
    cpu_at_3617 = None
    for rate in (3617.0, 7234.0, 14468.0, 28936.0, 57872.0):
        sent, got, cpu = _udp_trial(packets, rate)
        trials[str(int(rate))] = sent - got
        if rate == 3617.0:
            cpu_at_3617 = cpu * rate / sent  # CPU seconds per wall second of input
        if got == sent:
            best = rate
        else:
            break
    return BenchReport(
        name="velodyne.udp_loss_free_rate",
        what="highest tried packet rate (per s) with no loss over a real loopback UDP socket into the driver loop",
        measured=constant(best),
        baseline_name="HDL-32E dual-return packet rate",
        baseline=constant(float(HDL32E_DUAL_PPS)),
        unit="packets/s",
        figures={"lost_by_rate": trials, "receiver_cpu_share_at_3617_pps": round(cpu_at_3617 or 0.0, 4)},
    )
