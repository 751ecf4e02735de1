"""Benchmarks of the camera-only pipeline (`pothole bench mono.`), each with a baseline in the same process."""

from __future__ import annotations

from typing import Any

import numpy as np

from edge.config.schema import MonoConfig
from tools.bench.registry import BenchReport, constant, measure, register

DIPS_XY = ((7.3, -0.8), (9.3, 0.6), (11.3, -0.2))  # in the earlier frame: 6, 8 and 10 m ahead in the current


def _frames() -> tuple[np.ndarray, np.ndarray, Any]:
    """Two synthetic 1280x720 road frames with three dips: a textured plane moving 1.3 m (30 mph, gap 3)."""
    from edge.config import load_config, shipped_config_path
    from services.mono_pipeline.camera_model import CameraModel
    from services.mono_pipeline.motion import PlanarMotion

    cam_cfg = load_config(shipped_config_path()).camera["front"]
    cam = CameraModel.from_config(cam_cfg)
    rng = np.random.default_rng(0)
    tex = (rng.random((1024, 1024)) * 255).astype(np.uint8)
    import cv2

    tex = np.asarray(cv2.GaussianBlur(tex, (3, 3), 0.8), dtype=np.uint8)
    mo = PlanarMotion.from_speed(13.4, 0.0, 0.1)
    vv, uu = np.mgrid[0:720, 0:1280].astype(np.float64)

    def dip(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Depth (m, positive down) of three 0.5 m potholes 50 mm deep at 6, 8 and 10 m (earlier frame's x)."""
        out = np.zeros_like(x)
        for cx, cy in DIPS_XY:
            rho = np.hypot(x - cx, y - cy) / 0.25
            out = np.maximum(out, np.where(rho < 1, 0.05 * (1 - np.minimum(rho, 1) ** 6), 0.0))
        return out

    def render(shift_m: float) -> np.ndarray:
        g = cam.ground(uu.ravel(), vv.ravel(), 0.0)
        for _ in range(3):  # where each ray meets the dipped road (fixed point: the dips are shallow)
            g = cam.ground(uu.ravel(), vv.ravel(), -dip(np.nan_to_num(g[:, 0] + shift_m), np.nan_to_num(g[:, 1])))
        x = np.nan_to_num(g[:, 0] + shift_m, nan=0.0)
        y = np.nan_to_num(g[:, 1], nan=0.0)
        mx = np.mod(x / 0.005, 1024).astype(np.float32).reshape(720, 1280)
        my = np.mod(y / 0.005, 1024).astype(np.float32).reshape(720, 1280)
        return np.asarray(cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP))

    return render(mo.dx), render(0.0), (cam_cfg, cam, mo)


@register("mono.wireframe_severity_per_roi")
def bench_wireframe() -> BenchReport:
    from services.mono_pipeline import wireframe
    from services.mono_pipeline.severity_score import region_mask, severity

    cfg = MonoConfig()
    n = 128
    yy, xx = np.mgrid[0:n, 0:n].astype(float) - n / 2
    rho = np.hypot(xx, yy) / 45
    d = np.where(rho < 1, 0.05 * (1 - np.minimum(rho, 1) ** 6), 0).astype(np.float32)
    d += np.random.default_rng(0).normal(0, 0.001, d.shape).astype(np.float32)
    valid = np.ones(d.shape, bool)

    def run() -> None:
        z, _b, _wf = wireframe.build(d, valid, cfg.lambda_sigma, cfg.delta_px, cfg.alpha_deg)
        severity(d, z, region_mask(z, valid, cfg.region_level), cfg, metric=True, area_m2=0.3)

    return BenchReport(
        "mono.wireframe_severity_per_roi",
        f"normalise, gradient, boundary, graph, score: {n}x{n} ROI",
        measure(run, 30),
        "goal 4 ms per ROI (brief)",
        constant(0.004),
    )


@register("mono.motion_depth_per_roi")
def bench_motion_depth() -> BenchReport:
    import cv2

    from services.mono_pipeline.depth_source import FramePair
    from services.mono_pipeline.pipeline import make_source

    cur, prev, (_cam_cfg, cam, mo) = _frames()
    src = make_source(MonoConfig(), cam)
    pair = FramePair(cur, 0, prev, 0, mo)
    box = (560, 480, 720, 540)
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    x0, y0, x1, y1 = box
    a, b = np.ascontiguousarray(cur[y0:y1, x0:x1]), np.ascontiguousarray(prev[y0:y1, x0:x1])
    return BenchReport(
        "mono.motion_depth_per_roi",
        "warp + DIS flow + triangulation + plane fit, 160x60 px ROI",
        measure(lambda: src.patch(pair, box), 20),
        "bare cv2.DISOpticalFlow (medium) on the ROI",
        measure(lambda: dis.calc(a, b, None), 20),  # type: ignore[call-overload]
    )


@register("mono.service_frame")
def bench_service_frame() -> BenchReport:
    import cv2

    from services.mono_pipeline.pipeline import MonoPipeline

    cur, prev, (cam_cfg, _cam, _mo) = _frames()
    pipe = MonoPipeline(MonoConfig(), cam_cfg)
    bgr_prev, bgr_cur = cv2.cvtColor(prev, cv2.COLOR_GRAY2BGR), cv2.cvtColor(cur, cv2.COLOR_GRAY2BGR)
    state = {"t": 10**18}
    rois: list[int] = []

    def frame() -> None:
        t = state["t"]
        pipe.push_speed(t, 13.4, 0.0)
        pipe.remember(bgr_prev, t - 100_000_000)
        rois.append(pipe.process(bgr_cur, t).rois)
        state["t"] = t + 1_000_000_000

    st = measure(frame, 10, warmup=1)
    return BenchReport(
        "mono.service_frame",
        "one 1280x720 frame, no detector: band search (every frame) + ROIs (three potholes 6-10 m ahead) + tracks",
        st,
        "the 66.7 ms frame budget of 15 FPS (brief)",
        constant(1 / 15),
        figures={"fps": 1.0 / st.median, "rois_per_frame": float(np.mean(rois))},
    )
