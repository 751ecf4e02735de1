"""A few training iterations on a handful of synthetic photos, exported to ONNX and read by the detector.

torch is a training-time extra: without it this test skips (make test does not install torch)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.detect import OnnxDetector
from edge.detect.onnx_detector import resolve_layout
from tools.train_detector.dataset import load_samples
from tools.train_detector.train import load_train_config, train, training_samples

CONFIG = Path(__file__).resolve().parent.parent / "tools" / "train_detector" / "config.toml"


def synthetic_set(root: Path, n: int) -> None:
    rng = np.random.default_rng(0)
    img_dir = root / "synth" / "train" / "images"
    lab_dir = root / "synth" / "train" / "labels"
    img_dir.mkdir(parents=True)
    lab_dir.mkdir(parents=True)
    for i in range(n):
        w, h = (400, 300) if i % 2 else (320, 320)
        im = np.full((h, w, 3), 120, np.uint8) + rng.integers(0, 20, (h, w, 3), dtype=np.uint8)
        cx, cy, bw, bh = rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7), rng.uniform(0.1, 0.3), rng.uniform(0.1, 0.2)
        cv2.ellipse(im, (int(cx * w), int(cy * h)), (int(bw * w / 2), int(bh * h / 2)), 0, 0, 360, (30, 30, 30), -1)
        cv2.imwrite(str(img_dir / f"p{i}.jpg"), im)
        (lab_dir / f"p{i}.txt").write_text(f"0 {cx} {cy} {bw} {bh}")


def test_training_a_few_steps_exports_a_model_the_detector_reads(tmp_path: Path) -> None:
    if importlib.util.find_spec("torch") is None:
        pytest.skip("torch is not installed (a training-time extra: pip install torch==2.13.0)")
    synthetic_set(tmp_path / "data", 6)
    cfg = load_train_config(CONFIG)
    cfg["train"].update({"epochs": 2, "batch": 3, "input_size": 160, "max_minutes": 5.0})
    samples = load_samples(tmp_path / "data", ("synth",))
    onnx_path = train(cfg, tmp_path / "out", samples)
    assert onnx_path.is_file() and onnx_path.stat().st_size < 10_000_000
    det = OnnxDetector(onnx_path, input_size=320, confidence=0.0)
    assert det.input_size == 160  # the exported input is fixed
    im = cv2.imread(str(tmp_path / "data" / "synth" / "train" / "images" / "p1.jpg"))
    raw = det.raw(np.zeros((1, 3, 160, 160), np.float32))
    n = (20 * 20) + (10 * 10) + (5 * 5)
    assert raw.shape == (1, 5, n) and resolve_layout(raw.shape, "auto") == "yolov8"
    assert ((raw[0, 4] >= 0) & (raw[0, 4] <= 1)).all()  # sigmoid scores
    d = det.detect(im)
    assert len(d) > 0 and (d.boxes[:, 2] <= 400).all() and (d.boxes[:, 3] <= 300).all()


def test_training_samples_follow_train_on_and_never_take_test() -> None:
    cfg = load_train_config(CONFIG)
    parts = {name: [name] * n for name, n in (("train", 3), ("valid", 2), ("test", 1))}
    assert training_samples(cfg, parts) == ["train"] * 3 + ["valid"] * 2  # type: ignore[arg-type]  # the shipped
    cfg["train"]["train_on"] = ["train"]
    assert training_samples(cfg, parts) == ["train"] * 3  # type: ignore[arg-type]
    for bad in (["train", "test"], []):
        cfg["train"]["train_on"] = bad
        with pytest.raises(SystemExit, match="train_on"):
            training_samples(cfg, parts)  # type: ignore[arg-type]
