"""Camera driver benchmarks: 1280x720 frames read from a video file and published on a real Zenoh bus.

Each figure is per frame, beside the bare ``cv2.VideoCapture.read`` loop on the same file (the baseline) and
the 33.3 ms frame period of a 30 FPS camera (the budget). Publishing is the driver's own path
(``make_frame`` + drivers/camera_publish.py ``FramePublisher``) from one Zenoh session to a subscriber in a
second session, as between the driver and a service: through shared memory (the default) and, for
``camera.publish_bgr8_no_shm``, over loopback TCP. ``cpu_ms_per_frame`` is the process's CPU time (every thread,
Zenoh's and the in-process subscriber's included) per frame.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import msgspec
import numpy as np

from drivers.camera import make_frame
from drivers.camera_publish import FramePublisher
from drivers.camera_source import CaptureSource
from edge.bus import Bus
from edge.config import load_config, shipped_config_path
from edge.messages import CameraFrame
from tools.bench.registry import BenchReport, register, stats
from tools.net import free_port

WIDTH, HEIGHT, FRAMES = 1280, 720, 90
BUDGET_S = 1 / 30
KEY = "pothole/v1/bench/camera/front/frame"


def _video(folder: Path) -> Path:
    """A 1280x720 MJPG file of road-like texture (smooth shading plus grain) with a moving dark blob."""
    path = folder / "bench.avi"
    rng = np.random.default_rng(7)
    across = np.linspace(70, 150, WIDTH, dtype=np.float32)[None, :]
    base = across + np.linspace(0, 40, HEIGHT, dtype=np.float32)[:, None]
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (WIDTH, HEIGHT))
    for k in range(FRAMES):
        grey = base + rng.normal(0, 12, (HEIGHT, WIDTH)).astype(np.float32)
        img = np.clip(np.repeat(grey[:, :, None], 3, axis=2), 0, 255).astype(np.uint8)
        cv2.circle(img, (100 + 12 * k, 500), 60, (30, 30, 30), -1)
        writer.write(img)
    writer.release()
    return path


def _buses(shared_memory: bool) -> tuple[Bus, Bus]:
    cfg = load_config(shipped_config_path())
    eps = {"bench-camera": f"tcp/127.0.0.1:{free_port()}", "bench-consumer": f"tcp/127.0.0.1:{free_port()}"}
    bus = msgspec.structs.replace(cfg.bus, endpoints=eps, shared_memory=shared_memory)
    cfg = msgspec.structs.replace(cfg, bus=bus)
    return Bus(cfg, "bench-camera"), Bus(cfg, "bench-consumer")


def _per_frame(path: Path, step: Callable[[np.ndarray, int], None]) -> list[float]:
    """Seconds per frame of read (+ ``step``) over the whole file."""
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    samples: list[float] = []
    k = 0
    while True:
        t0 = time.perf_counter()
        ok, img = cap.read()
        if not ok:
            break
        step(img, k)
        samples.append(time.perf_counter() - t0)
        k += 1
    cap.release()
    return samples


def _publish_bench(name: str, encoding: str, shared_memory: bool) -> BenchReport:
    with tempfile.TemporaryDirectory() as tmp:
        path = _video(Path(tmp))
        baseline = stats(_per_frame(path, lambda img, k: None))
        pub_bus, sub_bus = _buses(shared_memory)
        try:
            pub = FramePublisher(pub_bus, KEY)
            sub = sub_bus.subscribe(KEY, CameraFrame, latest=True)
            src = CaptureSource(str(path), "file", WIDTH, HEIGHT, 30.0)
            grab = src.read()
            src.close()
            assert grab is not None
            deadline = time.monotonic() + 10
            while sub.received == 0 and time.monotonic() < deadline:  # wait until the sessions are connected
                pub.put(make_frame(grab, encoding, 90, 0, "bench", time.monotonic_ns()))
                time.sleep(0.05)
            before = sub.received
            sizes: list[int] = []

            def step(img: np.ndarray, k: int) -> None:
                grab.image, grab.frame_index, grab.stamp_ns = img, k, time.time_ns()
                frame = make_frame(grab, encoding, 90, k, "bench", time.monotonic_ns())
                sizes.append(pub.put(frame))

            cpu0 = time.process_time()
            samples = _per_frame(path, step)
            cpu_s = time.process_time() - cpu0
            measured = stats(samples)
            time.sleep(0.3)
            received = sub.received - before
            pub.close()
        finally:
            pub_bus.close()
            sub_bus.close()
    return BenchReport(
        name=name,
        what=f"read + {'JPEG encode (q90) + ' if encoding == 'jpeg' else ''}publish one {WIDTH}x{HEIGHT} frame "
        f"({'shared memory' if shared_memory else 'loopback TCP'})",
        measured=measured,
        baseline_name="bare cv2 VideoCapture.read loop on the same MJPG file",
        baseline=baseline,
        figures={
            "budget_s (30 FPS frame period)": round(BUDGET_S, 4),
            "median / budget": round(measured.median / BUDGET_S, 3),
            "max publish rate (FPS)": round(1 / measured.median, 1),
            "bare read rate (FPS)": round(1 / baseline.median, 1),
            "cpu_ms_per_frame (process, all threads)": round(1000 * cpu_s / measured.n, 2),
            "payload bytes per frame (median)": int(np.median(sizes)),
            "shared_memory": shared_memory,
            "frames published": measured.n,
            "frames received (latest-wins subscriber)": received,
        },
    )


@register("camera.publish_bgr8")
def bench_publish_bgr8() -> BenchReport:
    return _publish_bench("camera.publish_bgr8", "bgr8", shared_memory=True)


@register("camera.publish_bgr8_no_shm")
def bench_publish_bgr8_no_shm() -> BenchReport:
    return _publish_bench("camera.publish_bgr8_no_shm", "bgr8", shared_memory=False)


@register("camera.publish_jpeg")
def bench_publish_jpeg() -> BenchReport:
    return _publish_bench("camera.publish_jpeg", "jpeg", shared_memory=True)
