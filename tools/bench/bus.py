"""Bus overhead: a typed message through Bus/Subscription against raw Zenoh put/callback, same bytes."""

from __future__ import annotations

import threading
import time

import msgspec
import numpy as np

from edge.bus import Bus
from edge.config import Config, load_config
from edge.messages import Array, CameraFrame, LidarScan, decode, encode
from tools.bench.registry import BenchReport, register, stats
from tools.net import free_port


def _pair_config() -> Config:
    cfg = load_config(None)
    endpoints = {"bench-a": f"tcp/127.0.0.1:{free_port()}", "bench-b": f"tcp/127.0.0.1:{free_port()}"}
    return msgspec.structs.replace(cfg, bus=msgspec.structs.replace(cfg.bus, endpoints=endpoints))


def _frame(seq: int) -> CameraFrame:
    img = np.zeros((720, 1280, 3), np.uint8)
    return CameraFrame(
        stamp_ns=time.time_ns(),
        recv_mono_ns=time.monotonic_ns(),
        seq=seq,
        source="bench",
        width=1280,
        height=720,
        encoding="bgr8",
        image=Array.from_numpy(img),
    )


@register("bus.frame_1280x720_typed_vs_raw")
def bench_frame_latency() -> BenchReport:
    """Publish-to-decoded latency of a 2.7 MB BGR frame between two sessions, against raw Zenoh bytes."""
    cfg = _pair_config()
    a, b = Bus(cfg, "bench-a"), Bus(cfg, "bench-b")
    try:
        time.sleep(0.5)
        typed_key, raw_key = "bench/typed", "bench/raw"
        pub = a.publisher(typed_key, CameraFrame, latest=False)
        sub = b.subscribe(typed_key, CameraFrame)
        raw_got = threading.Event()
        raw_sub = b.session.declare_subscriber(raw_key, lambda s: raw_got.set())
        raw_pub = a.session.declare_publisher(raw_key)
        typed, raw = [], []
        payload = encode(_frame(0))
        for i in range(30):
            msg = _frame(i)
            t0 = time.perf_counter()
            pub.put(msg)
            got = sub.recv(timeout=5)
            if got is None:
                raise RuntimeError("typed frame not received within 5 s")
            got.msg.image.to_numpy()
            typed.append(time.perf_counter() - t0)
            raw_got.clear()
            t0 = time.perf_counter()
            raw_pub.put(payload)
            if not raw_got.wait(5):
                raise RuntimeError("raw frame not received within 5 s")
            raw.append(time.perf_counter() - t0)
        raw_sub.undeclare()
        raw_pub.undeclare()
    finally:
        a.close()
        b.close()
    m, base = stats(typed[3:]), stats(raw[3:])
    return BenchReport(
        name="bus.frame_1280x720_typed_vs_raw",
        what="CameraFrame 1280x720 bgr8: encode, put, receive, decode (two sessions, loopback TCP)",
        measured=m,
        baseline_name="raw Zenoh put of the same bytes to a callback",
        baseline=base,
        figures={"frame_bytes": len(payload)},
    )


@register("messages.scan_58k_codec")
def bench_scan_codec() -> BenchReport:
    """Encode + decode of a VLP-32C-sized scan (58k points), against a bare bytes copy of its arrays."""
    n = 58_000
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    u8 = np.zeros(n, np.uint8)
    scan = LidarScan(
        stamp_ns=1,
        recv_mono_ns=1,
        seq=1,
        source="bench",
        model="VLP-32C",
        return_mode="strongest",
        xyz=Array.from_numpy(xyz),
        t_offset_s=Array.from_numpy(np.zeros(n, np.float32)),
        ring=Array.from_numpy(u8),
        intensity=Array.from_numpy(u8),
        return_type=Array.from_numpy(u8),
    )

    def codec() -> None:
        decode(encode(scan), LidarScan).xyz.to_numpy()

    def copy() -> None:
        bytes(bytearray(xyz.tobytes() + u8.tobytes() * 3 + np.zeros(n, np.float32).tobytes()))

    samples_m, samples_b = [], []
    for _ in range(50):
        t0 = time.perf_counter()
        codec()
        samples_m.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        copy()
        samples_b.append(time.perf_counter() - t0)
    return BenchReport(
        name="messages.scan_58k_codec",
        what="LidarScan of 58k points: msgpack encode + validated decode",
        measured=stats(samples_m),
        baseline_name="bare copy of the same array bytes",
        baseline=stats(samples_b),
    )
