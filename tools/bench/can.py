"""CAN driver benchmarks: frames per second through the driver's per-frame path, and through slcan on a pty.

``can.toyota_decode_publish`` / ``can.j1939_decode_publish``: the driver's own per-frame path
(drivers/can.py ``CanDriver.handle``: route by id, checks, scaling, VehicleSpeed built and put on a real Zenoh
publisher whose subscriber sits in a second session over loopback TCP) on frames that are nearly all
configured speed frames (the worst case: almost every frame is published). The baseline is bare ``cantools``
``decode_message`` on the same frames. Frames: Toyota SPEED 0xB4 with valid checksums plus one KINEMATICS 0x24
yaw frame in ten, and J1939 CCVS1 at priority 3; generated here (no third-party recording is needed).

``can.slcan_loaded_bus``: the whole driver loop (``CanDriver.run``: python-can bus opened by the driver, bulk
slcan reader, filters, batches, health) reading a loaded 500 kbit/s Toyota bus (4,000 frames/s of which 3 %
are the configured messages) from the fake slcan adapter (tools/slcan_adapter.py) on a pseudo-terminal, the
adapter in a process of its own as a USB adapter would be; the baseline is python-can's own slcan reader (a
bare ``recv`` loop) on the same bytes.
"""

from __future__ import annotations

import multiprocessing
import random
import tempfile
import threading
import time
from collections.abc import Callable
from multiprocessing.synchronize import Event
from pathlib import Path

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
from tools.slcan_adapter import FakeSlcanAdapter, frame_line

FRAMES = 5000
ROUNDS = 7
BUS_FRAMES_PER_S = 4000  # a loaded 500 kbit/s bus
LOADED_FRAMES = 20_000  # 5 s of that bus per round
LOADED_ROUNDS = 3
OTHER_IDS = 60  # the ids of the rest of the car's traffic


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
        driver.set_decoder(decoder)
        db = load_dbc(f"builtin:{protocol}")

        def driver_path() -> None:
            for m in frames:
                driver.handle(m, time.monotonic_ns(), pub)

        plain = [(dbc_id(m), bytes(m.data)) for m in frames]

        def bare_cantools() -> None:
            for frame_id, data in plain:
                db.decode_message(frame_id, data)

        def decode_only() -> None:
            for m in frames:
                decoder.decode(m.arbitration_id, m.data, m.is_extended_id)

        decode_s = min(_timed(decode_only) for _ in range(ROUNDS))
        measured, baseline, thread_cpu = [], [], []
        for _ in range(ROUNDS):
            t0, c0 = time.perf_counter(), time.thread_time()
            driver_path()
            measured.append(time.perf_counter() - t0)
            thread_cpu.append(time.thread_time() - c0)
            t0 = time.perf_counter()
            bare_cantools()
            baseline.append(time.perf_counter() - t0)
        time.sleep(0.5)
        m, b = stats(measured), stats(baseline)
        published = driver.counts["published"]
        return BenchReport(
            name=name,
            what=f"{len(frames)} frames: driver route + decode + checks + VehicleSpeed published on Zenoh, per batch",
            measured=m,
            baseline_name="bare cantools decode_message on the same frames",
            baseline=b,
            unit="s",
            figures={
                "frames_per_s": round(len(frames) / m.median),
                "baseline_frames_per_s": round(len(frames) / b.median),
                "decode_only_frames_per_s": round(len(frames) / decode_s),
                "frames_per_s_of_thread_cpu (others' load left out)": round(len(frames) / stats(thread_cpu).median),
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


def _loaded_bus_frames(n: int) -> list[can.Message]:
    """A Toyota bus at BUS_FRAMES_PER_S: SPEED 50 Hz (checksummed), KINEMATICS and WHEEL_SPEEDS 80 Hz, the rest
    spread over OTHER_IDS other ids with random payloads."""
    rng = random.Random(6)
    out = []
    per_speed, per_80hz = BUS_FRAMES_PER_S // 50, BUS_FRAMES_PER_S // 80
    for i in range(n):
        if i % per_speed == 0:
            raw = rng.randrange(12000)
            body = bytes([0, 0, 0, 0, i & 0xFF, raw >> 8, raw & 0xFF])
            data = body + bytes([toyota_checksum(0xB4, body + b"\0")])
            out.append(can.Message(arbitration_id=0xB4, is_extended_id=False, data=data))
        elif i % per_80hz == 1:
            out.append(
                can.Message(arbitration_id=0x24, is_extended_id=False, data=bytes([2, rng.randrange(256)]) + bytes(6))
            )
        elif i % per_80hz == per_80hz // 2:
            out.append(can.Message(arbitration_id=0xAA, is_extended_id=False, data=bytes.fromhex("1A6F1A6F1A6F1A6F")))
        else:
            other = 0x100 + 7 * (i % OTHER_IDS)
            out.append(can.Message(arbitration_id=other, is_extended_id=False, data=rng.randbytes(8)))
    return out


def _adapter_process(link: str, n: int, started: Event) -> None:
    """A fake slcan adapter at ``link`` that writes the loaded bus's n frames as fast as the host reads them."""
    blob = b"".join(frame_line(m) for m in _loaded_bus_frames(n))
    with FakeSlcanAdapter(link) as adapter:
        if not adapter.wait_open(60):
            return
        time.sleep(0.2)  # the host's open replies are out of the way
        started.set()
        adapter.pty.write(blob, timeout=120)
        deadline = time.monotonic() + 120
        while adapter.is_open and time.monotonic() < deadline:  # plugged in until the host closes
            time.sleep(0.05)


def _through_slcan(link: Path, n: int, read: Callable[[Event], float]) -> float:
    """Seconds from the adapter's first byte to the n-th frame read by ``read`` (which returns that time)."""
    ctx = multiprocessing.get_context("spawn")
    started = ctx.Event()
    child = ctx.Process(target=_adapter_process, args=(str(link), n, started), daemon=True)
    child.start()
    try:
        return read(started)
    finally:
        child.join(10)
        if child.is_alive():
            child.terminate()


@register("can.slcan_loaded_bus")
def slcan_loaded_bus() -> BenchReport:
    base = load_config(shipped_config_path())
    eps = {"driver-can-vehicle": f"tcp/127.0.0.1:{free_port()}", "bench-consumer": f"tcp/127.0.0.1:{free_port()}"}
    frames = _loaded_bus_frames(LOADED_FRAMES)
    speeds = sum(1 for m in frames if m.arbitration_id == 0xB4)
    with tempfile.TemporaryDirectory(prefix="pothole-bench-can-") as tmp:
        link = Path(tmp) / "can"
        ccfg = msgspec.structs.replace(base.can["vehicle"], channel=str(link), slcan_open_delay_s=0.0)
        cfg = msgspec.structs.replace(base, bus=msgspec.structs.replace(base.bus, endpoints=eps), can={"vehicle": ccfg})
        producer, consumer = Bus(cfg, "driver-can-vehicle"), Bus(cfg, "bench-consumer")
        sub = consumer.subscribe(keys.vehicle_speed(cfg.vehicle.id, "vehicle"), VehicleSpeed, depth=speeds * 10)
        time.sleep(1.0)  # let the sessions connect
        counts: list[dict[str, int]] = []

        def driver_reads(started: Event) -> float:
            proc = Process("driver-can-vehicle", cfg)
            proc.bus = producer
            driver = CanDriver(proc, "vehicle")
            worker = threading.Thread(target=driver.run, name="can-driver", daemon=True)
            worker.start()
            try:
                if not started.wait(60):
                    raise RuntimeError("the driver never opened the fake adapter")
                t0 = time.perf_counter()
                deadline = time.monotonic() + 120
                while driver.counts["frames"] < LOADED_FRAMES and time.monotonic() < deadline:
                    time.sleep(0.002)
                return time.perf_counter() - t0
            finally:
                proc.stop()
                worker.join(5)
                counts.append(dict(driver.counts))

        def python_can_reads(started: Event) -> float:
            bus = can.Bus(interface="slcan", channel=str(link), bitrate=500_000, sleep_after_open=0, listen_only=True)
            try:
                if not started.wait(60):
                    raise RuntimeError("python-can never opened the fake adapter")
                t0 = time.perf_counter()
                got = 0
                while got < LOADED_FRAMES and bus.recv(timeout=2.0) is not None:
                    got += 1
                return time.perf_counter() - t0
            finally:
                bus.shutdown()

        def when_there(fn: Callable[[Event], float]) -> Callable[[Event], float]:
            def wait_link(started: Event) -> float:
                deadline = time.monotonic() + 60
                while not link.exists() and time.monotonic() < deadline:
                    time.sleep(0.01)
                return fn(started)

            return wait_link

        try:
            measured = [_through_slcan(link, LOADED_FRAMES, driver_reads) for _ in range(LOADED_ROUNDS)]
            baseline = [_through_slcan(link, LOADED_FRAMES, when_there(python_can_reads))]
            time.sleep(0.5)
        finally:
            consumer.close()
            producer.close()
    m, b = stats(measured), stats(baseline)
    last = counts[-1]
    return BenchReport(
        name="can.slcan_loaded_bus",
        what=f"{LOADED_FRAMES} frames of a loaded bus through slcan on a pty into the driver loop, per batch",
        measured=m,
        baseline_name="python-can's slcan reader, bare recv loop, on the same bytes",
        baseline=b,
        figures={
            "frames_per_s": round(LOADED_FRAMES / m.median),
            "baseline_frames_per_s": round(LOADED_FRAMES / b.median),
            "bus_frames_per_s (500 kbit/s, loaded)": BUS_FRAMES_PER_S,
            "frames counted (last round)": last.get("frames", 0),
            "unknown (last round)": last.get("unknown", 0),
            "speeds published (last round)": last.get("published", 0),
            "speed frames sent per round": speeds,
            "speeds received by the subscriber (all rounds)": sub.received,
        },
    )
