"""Detection metrics and `pothole model eval` (a real CLI process on a YOLO-labelled folder)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from datapath import test_data
from detector_onnx import constant_model, yolov8_output

from edge.detect.metrics import average_precision, bootstrap_map50, match_image, mean_ap, precision_recall_f1

REPO = Path(__file__).resolve().parent.parent
MODELS = REPO / "edge" / "data" / "models"


def box(*v: float) -> np.ndarray:
    return np.array([v], np.float32)


def test_perfect_partial_and_missing_detections() -> None:
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], np.float32)
    gc = np.zeros(2, np.int64)
    perfect = match_image(gt, np.array([0.9, 0.8]), gc, gt, gc)
    assert mean_ap([perfect], 0) == pytest.approx(1.0)
    assert mean_ap([perfect]) == pytest.approx(1.0)
    # one box found at IoU ~0.68: counts at 0.5, not at 0.75; the other missed
    shifted = match_image(box(0, 0, 10, 13.5), np.array([0.9]), np.zeros(1, np.int64), gt, gc)
    assert shifted.tp[0, 0] and not shifted.tp[0, 5]
    assert mean_ap([shifted], 0) == pytest.approx(0.5, abs=0.01)
    p, r, f1 = precision_recall_f1([shifted], 0.5)
    assert (p, r) == (1.0, 0.5) and f1 == pytest.approx(2 / 3)
    none = match_image(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), gt, gc)
    assert mean_ap([none], 0) == 0.0
    assert average_precision(np.zeros(0, bool), np.zeros(0), 0) != average_precision(np.zeros(0, bool), np.zeros(0), 0)


def test_a_detection_matches_one_box_only_and_classes_must_agree() -> None:
    gt = box(0, 0, 10, 10)
    r = match_image(np.concatenate([gt, gt]), np.array([0.9, 0.8]), np.zeros(2, np.int64), gt, np.zeros(1, np.int64))
    assert r.tp[:, 0].tolist() == [True, False]
    other = match_image(gt, np.array([0.9]), np.ones(1, np.int64), gt, np.zeros(1, np.int64))
    assert not other.tp.any()


def test_bootstrap_interval_brackets_the_estimate() -> None:
    rng = np.random.default_rng(1)
    results = []
    for _ in range(40):
        gt = box(10, 10, 50, 50)
        hit = rng.random() < 0.7
        det = gt if hit else box(100, 100, 120, 120)
        results.append(match_image(det, np.array([rng.random()]), np.zeros(1, np.int64), gt, np.zeros(1, np.int64)))
    lo, hi = bootstrap_map50(results, 300, seed=0)
    assert lo < mean_ap(results, 0) < hi
    assert bootstrap_map50(results, 300, seed=0) == (lo, hi)


def write_folder(root: Path) -> tuple[Path, Path]:
    images, labels = root / "images", root / "labels"
    images.mkdir(parents=True)
    labels.mkdir()
    for i in range(3):
        cv2.imwrite(str(images / f"im{i}.jpg"), np.full((480, 640, 3), 90, np.uint8))
        # (100, 100)-(200, 180) in pixels of the 640x480 image, and a second box in im2 that nobody finds
        extra = "\n0 0.8 0.8 0.1 0.1" if i == 2 else ""
        (labels / f"im{i}.txt").write_text(f"0 {150 / 640} {140 / 480} {100 / 640} {80 / 480}{extra}")
    return images, labels


def run_eval(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "edge", "model", "eval", *args], capture_output=True, text=True, timeout=120, cwd=REPO
    )


def test_model_eval_cli_scores_a_folder(tmp_path: Path) -> None:
    images, labels = write_folder(tmp_path / "set")
    # the model's box at the 320 input: frame box (100, 100)-(200, 180) at scale 0.5, 40 px top padding
    model = constant_model(tmp_path / "m.onnx", yolov8_output([(75.0, 110.0, 50.0, 40.0, 0.9)], nc=1))
    out = run_eval(
        "--images", str(images), "--labels", str(labels), "--model", str(model), "--json", "--bootstrap", "100"
    )
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    for k in ("map50", "map50_ci", "map50_95", "precision", "recall", "f1", "images", "boxes"):
        assert k in rep
    assert (rep["images"], rep["boxes"]) == (3, 4)
    assert rep["precision"] == 1.0 and rep["recall"] == 0.75
    assert rep["map50"] == pytest.approx(0.75, abs=0.01) and rep["map50_95"] > 0.7
    assert rep["baseline"]["map50"] < rep["map50"]
    text = run_eval("--images", str(images), "--labels", str(labels), "--model", str(model), "--bootstrap", "50")
    assert text.returncode == 0 and "mAP@0.5" in text.stdout and "baseline" in text.stdout


def test_model_eval_cli_rejects_bad_arguments_clearly(tmp_path: Path) -> None:
    out = run_eval("--images", str(tmp_path / "nope"), "--labels", str(tmp_path))
    assert out.returncode == 2 and "--images: not a folder" in out.stderr
    images, labels = write_folder(tmp_path / "set")
    out = run_eval("--images", str(images), "--labels", str(labels), "--model", str(tmp_path / "x.onnx"))
    assert out.returncode == 2 and "not found" in out.stderr


def test_shipped_model_reproduces_the_model_card_on_the_test_split() -> None:
    """`pothole model eval --split-file` on the de-duplicated test split gives the figures in the card."""
    root = test_data("pothole_images").parent
    card = json.loads((MODELS / "pothole-det.metrics.json").read_text())
    out = run_eval(
        "--split-file",
        str(REPO / "tools/train_detector/splits/test.txt"),
        "--data-root",
        str(root),
        "--json",
        "--threads",
        "2",
    )
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["model_sha256"] == card["model_sha256"]
    assert (rep["images"], rep["boxes"]) == (card["images"], card["boxes"])
    for k in ("map50", "map50_95", "precision", "recall", "f1"):
        assert rep[k] == pytest.approx(card[k], abs=0.002), k
    for a, b in zip(rep["map50_ci"], card["map50_ci"], strict=True):
        assert a == pytest.approx(b, abs=0.005)


def test_shipped_model_is_small_and_has_the_yolov8_layout() -> None:
    from edge.detect import OnnxDetector
    from edge.detect.model_path import shipped_model_path
    from edge.detect.onnx_detector import resolve_layout

    path = shipped_model_path()
    assert path.is_file() and path.stat().st_size <= 10 * 1024 * 1024
    det = OnnxDetector(path)
    assert det.input_size == 320
    raw = det.raw(np.zeros((1, 3, 320, 320), np.float32))
    assert raw.shape == (1, 5, 2100) and resolve_layout(raw.shape, "auto") == "yolov8"
    assert "MODEL_CARD.md" in {p.name for p in MODELS.iterdir()}
