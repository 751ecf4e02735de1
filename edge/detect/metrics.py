"""Detection metrics: per-image matching, COCO-style AP (101-point), mAP@0.5 and @0.5:0.95, P/R/F1, and a
bootstrap (over images) confidence interval for mAP@0.5."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IOU_THRESHOLDS = np.round(np.arange(0.5, 0.96, 0.05), 2)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of xyxy boxes a (M, 4) with b (N, 4) -> (M, N)."""
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]))
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    return np.asarray(inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12))


@dataclass
class ImageResult:
    """One image: detections sorted by score, their class, TP flags per IoU threshold, and GT counts."""

    scores: np.ndarray  # (D,)
    classes: np.ndarray  # (D,)
    tp: np.ndarray  # (D, T) bool
    gt_classes: np.ndarray  # (G,)


def match_image(
    det_boxes: np.ndarray,
    det_scores: np.ndarray,
    det_classes: np.ndarray,
    gt_boxes: np.ndarray,
    gt_classes: np.ndarray,
    thresholds: np.ndarray = IOU_THRESHOLDS,
) -> ImageResult:
    """Greedy by score: each detection takes the unmatched same-class GT of highest IoU >= threshold."""
    order = np.argsort(-det_scores, kind="stable")
    db, ds, dc = det_boxes[order], det_scores[order], det_classes[order]
    ious = iou_matrix(db, gt_boxes)
    same = dc[:, None] == gt_classes[None, :]
    tp = np.zeros((len(db), len(thresholds)), bool)
    for t, thr in enumerate(thresholds):
        taken = np.zeros(len(gt_boxes), bool)
        for d in range(len(db)):
            cand = np.where(same[d] & ~taken & (ious[d] >= thr), ious[d], -1.0)
            if cand.size and cand.max() >= 0:
                g = int(cand.argmax())
                taken[g] = True
                tp[d, t] = True
    return ImageResult(ds.astype(np.float64), dc.astype(np.int64), tp, gt_classes.astype(np.int64))


def average_precision(tp: np.ndarray, scores: np.ndarray, n_gt: int) -> float:
    """COCO 101-point interpolated AP of detections (tp flags, scores) against n_gt ground-truth boxes."""
    if n_gt == 0:
        return float("nan")
    if tp.size == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    hits = tp[order].astype(np.float64)
    ctp = np.cumsum(hits)
    cfp = np.cumsum(1.0 - hits)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1e-12)
    env = np.maximum.accumulate(precision[::-1])[::-1]
    grid = np.linspace(0, 1, 101)
    idx = np.searchsorted(recall, grid, side="left")
    vals = np.where(idx < len(env), env[np.minimum(idx, len(env) - 1)], 0.0)
    return float(vals.mean())


def _concat(results: list[ImageResult]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = len(IOU_THRESHOLDS)
    scores = np.concatenate([r.scores for r in results]) if results else np.zeros(0)
    classes = np.concatenate([r.classes for r in results]) if results else np.zeros(0, np.int64)
    tp = np.concatenate([r.tp for r in results]) if results else np.zeros((0, t), bool)
    gts = np.concatenate([r.gt_classes for r in results]) if results else np.zeros(0, np.int64)
    return scores, classes, tp, gts


def mean_ap(results: list[ImageResult], threshold_index: slice | int = slice(None)) -> float:
    """mAP over classes present in the ground truth (and thresholds selected by index)."""
    scores, classes, tp, gts = _concat(results)
    cls_ids = np.unique(gts)
    if cls_ids.size == 0:
        return float("nan")
    per_cls = []
    cols = np.atleast_1d(np.arange(len(IOU_THRESHOLDS))[threshold_index])
    for c in cls_ids:
        m = classes == c
        n_gt = int((gts == c).sum())
        per_cls.append(np.mean([average_precision(tp[m, k], scores[m], n_gt) for k in cols]))
    return float(np.mean(per_cls))


def precision_recall_f1(results: list[ImageResult], confidence: float) -> tuple[float, float, float]:
    """At IoU 0.5, counting detections with score >= confidence."""
    scores, _, tp, gts = _concat(results)
    keep = scores >= confidence
    ntp = int(tp[keep, 0].sum())
    ndet = int(keep.sum())
    p = ntp / ndet if ndet else 0.0
    r = ntp / len(gts) if len(gts) else 0.0
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return p, r, f1


def bootstrap_map50(
    results: list[ImageResult], n: int = 1000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile interval of mAP@0.5 over images resampled with replacement."""
    if not results:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n):
        pick = rng.integers(0, len(results), len(results))
        v = mean_ap([results[i] for i in pick], 0)
        if not np.isnan(v):
            vals.append(v)
    if not vals:
        return (float("nan"), float("nan"))
    lo, hi = np.quantile(vals, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)
