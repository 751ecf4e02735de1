"""CAN driver benchmarks: frames per second through the driver's decode + publish path.

The measured loop is the driver's own per-frame path (drivers/can.py ``CanDriver._handle`` after
``decoder.decode``: checks, scaling, VehicleSpeed built and put on a real Zenoh publisher whose subscriber
sits in a second session over loopback TCP). The baseline is bare ``cantools`` ``decode_message`` on the same
frames. Frames: Toyota SPEED 0xB4 with valid checksums plus one KINEMATICS 0x24 yaw frame in ten, and J1939
CCVS1 at priority 3; generated here (no third-party recording is needed).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable

import can
import msgspec

from drivers.can import CanDriver
from drivers.can_decode import load_dbc, make_decoder, toyota_checksum
from edge import keys
from edge.bus import Bus
from edge.config import load_config, shipped_config_path
from edge.messages import VehicleSpeed
from edge.runtime import Process
from tools.bench.registry import BenchReport, register, stats
from tools.net import free_port

FRAMES = 5000
ROUNDS = 7


def _toyota_frames(n: int) -> list[can.Message]:
    rng = random.Random(4)
    out = []
    for i in range(n):
        if i % 10 == 9:
            out.append(
                can.Message(arbitration_id=0x24, is_extended_id=False, data=bytes([2, rng.randrange(256)]) + bytes(6))
            )
            continue
        raw = rng.randrange(25001)
        body = bytes([0, 0, 0, 0, i & 0xFF, raw >> 8, raw & 0xFF])
        out.append(
            can.Message(
                arbitration_id=0xB4, is_extended_id=False, data=body + bytes([toyota_checksum(0xB4, body + b"\0")])
            )
        )
    return out


def _j1939_frames(n: int, sa: int) -> list[can.Message]:
    rng = random.Random(5)
    can_id = (3 << 26) | (0xFEF1 << 8) | sa
    return [
        can.Message(
            arbitration_id=can_id,
            is_extended_id=True,
            data=b"\xff" + rng.randrange(0xFB00).to_bytes(2, "little") + b"\xff" * 5,
        )
        for _ in range(n)
    ]


def _timed(fn: Callable[[], None]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _bench(name: str, protocol: str, frames: list[can.Message], dbc_id: Callable[[can.Message], int]) -> BenchReport:
    base = load_config(shipped_config_path())
    eps = {"driver-can-vehicle": f"tcp/127.0.0.1:{free_port()}", "bench-consumer": f"tcp/127.0.0.1:{free_port()}"}
    ccfg = msgspec.structs.replace(
        base.can["vehicle"],
        protocol=protocol,
        dbc=f"builtin:{protocol}",
        j1939_source_address=0x00 if protocol == "j1939" else None,
    )
    cfg = msgspec.structs.replace(base, bus=msgspec.structs.replace(base.bus, endpoints=eps), can={"vehicle": ccfg})
    proc = Process("driver-can-vehicle", cfg)
    producer, consumer = Bus(cfg, "driver-can-vehicle"), Bus(cfg, "bench-consumer")
    try:
        proc.bus = producer
        key = keys.vehicle_speed(cfg.vehicle.id, "vehicle")
        sub = consumer.subscribe(key, VehicleSpeed, depth=FRAMES * ROUNDS * 2)
        pub = producer.publisher(key, VehicleSpeed)
        time.sleep(1.0)  # let the sessions connect
        driver = CanDriver(proc, "vehicle")
        decoder = make_decoder(ccfg)
        db = load_dbc(f"builtin:{protocol}")

        def driver_path() -> None:
            for m in frames:
                driver._handle(decoder.decode(m.arbitration_id, m.data, m.is_extended_id), m, time.monotonic_ns(), pub)

        plain = [(dbc_id(m), bytes(m.data)) for m in frames]

        def bare_cantools() -> None:
            for frame_id, data in plain:
                db.decode_message(frame_id, data)

        def decode_only() -> None:
            for m in frames:
                decoder.decode(m.arbitration_id, m.data, m.is_extended_id)

        decode_s = min(_timed(decode_only) for _ in range(ROUNDS))
        measured, baseline = [], []
        for _ in range(ROUNDS):
            t0 = time.perf_counter()
            driver_path()
            measured.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            bare_cantools()
            baseline.append(time.perf_counter() - t0)
        time.sleep(0.5)
        m, b = stats(measured), stats(baseline)
        published = driver.counts["published"]
        return BenchReport(
            name=name,
            what=f"{len(frames)} frames: driver decode + checks + VehicleSpeed published on Zenoh, per batch",
            measured=m,
            baseline_name="bare cantools decode_message on the same frames",
            baseline=b,
            unit="s",
            figures={
                "frames_per_s": round(len(frames) / m.median),
                "baseline_frames_per_s": round(len(frames) / b.median),
                "decode_only_frames_per_s": round(len(frames) / decode_s),
                "published": published,
                "received_by_subscriber": sub.pending(),
                "errors": {k: v for k, v in driver.counts.items() if k in ("checksum", "range", "length")},
            },
        )
    finally:
        consumer.close()
        producer.close()


@register("can.toyota_decode_publish")
def toyota_decode_publish() -> BenchReport:
    return _bench("can.toyota_decode_publish", "toyota", _toyota_frames(FRAMES), lambda m: m.arbitration_id)


@register("can.j1939_decode_publish")
def j1939_decode_publish() -> BenchReport:
    return _bench("can.j1939_decode_publish", "j1939", _j1939_frames(FRAMES, 0x00), lambda m: 0x18FEF1FE)
