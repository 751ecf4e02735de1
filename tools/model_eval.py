"""`pothole model eval`: score a detector model on a YOLO-labelled folder.

    pothole model eval --images DIR --labels DIR [--model PATH] [--json]
    pothole model eval --split-file tools/train_detector/splits/test.txt [--data-root DIR] [--json]

Reports mAP@0.5 (with a bootstrap confidence interval over images), mAP@0.5:0.95, and precision, recall and F1
at IoU 0.5 and the confidence threshold, beside a baseline that knows nothing of the image (one centred box
of half the image's width and height), so the number means something. The shipped model is used when no
--model is given. Exit status 0 whenever the evaluation completed (whatever the scores), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edge.detect import ModelError, OnnxDetector
from edge.detect.metrics import (
    ImageResult,
    bootstrap_map50,
    match_image,
    mean_ap,
    precision_recall_f1,
)
from edge.detect.model_path import shipped_model_path

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".webp"}
REPO = Path(__file__).resolve().parent.parent
EVAL_CONFIDENCE = 0.001  # candidates kept for the AP curve


class EvalError(ValueError):
    pass


@dataclass(frozen=True)
class Item:
    image: Path
    label: Path


def default_data_root() -> Path:
    return Path(os.environ.get("POTHOLE_TEST_DATA", str(REPO.parent / "shared" / "data")))


def items_from_dirs(images: Path, labels: Path) -> list[Item]:
    if not images.is_dir():
        raise EvalError(f"--images: not a folder: {images}")
    if not labels.is_dir():
        raise EvalError(f"--labels: not a folder: {labels}")
    return [Item(p, labels / f"{p.stem}.txt") for p in sorted(images.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]


def items_from_split(split_file: Path, root: Path) -> list[Item]:
    from tools.train_detector.dataset import label_path_for, read_split

    if not split_file.is_file():
        raise EvalError(f"--split-file: not a file: {split_file}")
    out = []
    for rel in read_split(split_file):
        image = root / rel
        try:
            label = label_path_for(image)
        except ValueError:
            raise EvalError(f"{split_file}: {rel}: not an <split>/images/<name> path") from None
        out.append(Item(image, label))
    return out


def read_yolo_labels(path: Path, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """YOLO 'class cx cy w h' (normalised) -> pixel xyxy boxes and classes; a missing file is no boxes."""
    from tools.train_detector.dataset import read_labels

    b, c = read_labels(path)
    xyxy = np.stack(
        [
            (b[:, 0] - b[:, 2] / 2) * width,
            (b[:, 1] - b[:, 3] / 2) * height,
            (b[:, 0] + b[:, 2] / 2) * width,
            (b[:, 1] + b[:, 3] / 2) * height,
        ],
        1,
    ).reshape(-1, 4)
    return xyxy.astype(np.float32), c.astype(np.int64)


def centre_box_baseline(width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    box = np.array([[width * 0.25, height * 0.25, width * 0.75, height * 0.75]], np.float32)
    return box, np.ones(1), np.zeros(1, np.int64)


def evaluate(det: OnnxDetector, items: list[Item], confidence: float, bootstrap: int, seed: int) -> dict[str, Any]:
    results: list[ImageResult] = []
    baseline: list[ImageResult] = []
    problems: list[str] = []
    boxes = 0
    ms: list[float] = []
    det.confidence = EVAL_CONFIDENCE
    for it in items:
        img = cv2.imread(str(it.image), cv2.IMREAD_COLOR)
        if img is None:
            problems.append(f"{it.image}: not a readable image")
            continue
        h, w = img.shape[:2]
        try:
            gt, gc = read_yolo_labels(it.label, w, h)
        except ValueError as exc:
            problems.append(str(exc))
            continue
        t0 = time.perf_counter()
        d = det.detect(img)
        ms.append((time.perf_counter() - t0) * 1e3)
        results.append(match_image(d.boxes, d.scores, d.classes.astype(np.int64), gt, gc))
        baseline.append(match_image(*centre_box_baseline(w, h), gt, gc))
        boxes += len(gt)
    p, r, f1 = precision_recall_f1(results, confidence)
    lo, hi = bootstrap_map50(results, bootstrap, seed)
    blo, bhi = bootstrap_map50(baseline, bootstrap, seed)
    return {
        "model": str(det.path),
        "model_sha256": det.sha256,
        "input_size": det.input_size,
        "images": len(results),
        "boxes": boxes,
        "map50": mean_ap(results, 0),
        "map50_ci": [lo, hi],
        "map50_95": mean_ap(results),
        "precision": p,
        "recall": r,
        "f1": f1,
        "confidence": confidence,
        "nms_iou": det.iou,
        "ms_per_image_median": float(np.median(ms)) if ms else None,
        "baseline": {
            "what": "one centred box of half the image's width and height, score 1",
            "map50": mean_ap(baseline, 0),
            "map50_ci": [blo, bhi],
            "map50_95": mean_ap(baseline),
        },
        "bootstrap": {"resamples": bootstrap, "seed": seed, "level": 0.95, "over": "images"},
        "problems": problems,
    }


def format_text(rep: dict[str, Any]) -> str:
    b = rep["baseline"]
    lines = [
        f"model        {rep['model']} ({rep['input_size']} px, sha256 {rep['model_sha256'][:12]})",
        f"images       {rep['images']}  boxes {rep['boxes']}",
        f"mAP@0.5      {rep['map50']:.3f}  (95% bootstrap CI {rep['map50_ci'][0]:.3f}-{rep['map50_ci'][1]:.3f})",
        f"mAP@.5:.95   {rep['map50_95']:.3f}",
        f"P / R / F1   {rep['precision']:.3f} / {rep['recall']:.3f} / {rep['f1']:.3f}  "
        f"(IoU 0.5, confidence >= {rep['confidence']})",
        f"baseline     mAP@0.5 {b['map50']:.3f} (CI {b['map50_ci'][0]:.3f}-{b['map50_ci'][1]:.3f}), "
        f"mAP@.5:.95 {b['map50_95']:.3f}: {b['what']}",
    ]
    if rep["ms_per_image_median"] is not None:
        lines.append(f"speed        {rep['ms_per_image_median']:.1f} ms per image (median, preprocess + model + NMS)")
    for p in rep["problems"]:
        lines.append(f"skipped      {p}")
    return "\n".join(lines)


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="model_command", metavar="SUBCOMMAND", required=True)
    ev = sub.add_parser("eval", help="evaluate a detector model on a YOLO-labelled folder")
    ev.add_argument("--images", type=Path, help="folder of images (or, with --split-file, the data root)")
    ev.add_argument("--labels", type=Path, help="folder of YOLO label files named like the images")
    ev.add_argument("--split-file", type=Path, help="a file of image paths relative to the data root")
    ev.add_argument("--data-root", type=Path, default=None, help="root of --split-file paths")
    ev.add_argument("--model", type=Path, default=None, help="ONNX model (default: the shipped model)")
    ev.add_argument("--input-size", type=int, default=320)
    ev.add_argument("--conf", type=float, default=0.25, help="confidence threshold for precision/recall/F1")
    ev.add_argument("--iou", type=float, default=0.45, help="NMS IoU threshold")
    ev.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples for the mAP@0.5 interval")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--threads", type=int, default=0, help="onnxruntime threads (0: its default)")
    ev.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    try:
        if args.split_file is not None:
            root = args.data_root or args.images or default_data_root()
            items = items_from_split(args.split_file, root)
        elif args.images is not None and args.labels is not None:
            items = items_from_dirs(args.images, args.labels)
        else:
            raise EvalError("give --images DIR --labels DIR, or --split-file FILE")
        if not items:
            raise EvalError("no images to evaluate")
        model = args.model or shipped_model_path()
        det = OnnxDetector(model, input_size=args.input_size, iou=args.iou, threads=args.threads)
    except (EvalError, ModelError) as exc:
        print(f"pothole model eval: {exc}", file=sys.stderr)
        return 2
    rep = evaluate(det, items, args.conf, args.bootstrap, args.seed)
    print(json.dumps(rep) if args.json else format_text(rep))
    return 0
