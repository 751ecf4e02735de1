"""The severity score of one ROI and its class (Suresh Kumar et al.), and the contour irregularity.

s = w_d * depth term + w_v * variance term + w_a * area term + w_c * contour irregularity, each term in [0, 1]:
metric depth: mean depth / depth_ref, variance / (depth_ref / 2)^2, area / area_ref; relative depth: mean Z,
4 * variance of Z, the region's fraction of the ROI. Irregularity = 1 - 4 pi A / P^2 of the region's outer
contour (0 for a disc, towards 1 for a ragged outline). Classes: minor (s < eta1), moderate (< eta2), severe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edge.config.schema import MonoConfig


def region_mask(z: np.ndarray, valid: np.ndarray, level: float) -> np.ndarray:
    """The connected region of Z >= level that holds the deepest valid cell."""
    m = (z >= level) & valid
    if not m.any():
        return m
    n, labels = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    zz = np.where(m, z, -1.0)
    iy, ix = np.unravel_index(int(np.argmax(zz)), z.shape)
    return np.asarray(labels == labels[iy, ix]) if n > 1 else m


def outer_contour(mask: np.ndarray) -> np.ndarray:
    """(K, 2) int32 x, y of the largest outer contour of a mask (empty when the mask is)."""
    m = np.ascontiguousarray(mask.astype(np.uint8))
    if not m.any():
        return np.zeros((0, 2), np.int32)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return np.asarray(max(contours, key=cv2.contourArea).reshape(-1, 2), dtype=np.int32)


def contour_irregularity(mask: np.ndarray) -> float:
    """1 - 4 pi A / P^2 of the largest outer contour, in [0, 1] (0 when there is no proper contour)."""
    c = outer_contour(mask)
    if c.shape[0] < 5:
        return 0.0
    area = float(np.count_nonzero(mask))
    perim = float(cv2.arcLength(c.reshape(-1, 1, 2), True)) + math.pi  # the half-cell rim all round
    if perim <= 0:
        return 0.0
    return float(np.clip(1.0 - 4.0 * math.pi * area / (perim * perim), 0.0, 1.0))


@dataclass(frozen=True)
class Score:
    score: float
    klass: str  # minor / moderate / severe
    depth_term: float
    variance_term: float
    area_term: float
    irregularity: float


def classify(score: float, eta1: float, eta2: float) -> str:
    if score < eta1:
        return "minor"
    if score < eta2:
        return "moderate"
    return "severe"


def severity(
    depth: np.ndarray, z: np.ndarray, region: np.ndarray, cfg: MonoConfig, *, metric: bool, area_m2: float | None = None
) -> Score:
    """The score of a region: ``depth`` in metres when ``metric`` (area_m2 then required), else Z is used."""
    if not region.any():
        return Score(0.0, classify(0.0, cfg.eta1, cfg.eta2), 0.0, 0.0, 0.0, 0.0)
    if metric:
        vals = depth[region].astype(np.float64)
        d_term = float(np.clip(vals.mean() / cfg.depth_ref_m, 0.0, 1.0))
        v_term = float(np.clip(vals.var() / (cfg.depth_ref_m / 2) ** 2, 0.0, 1.0))
        a_term = float(np.clip((area_m2 or 0.0) / cfg.area_ref_m2, 0.0, 1.0))
    else:
        vals = z[region].astype(np.float64)
        d_term = float(np.clip(vals.mean(), 0.0, 1.0))
        v_term = float(np.clip(4.0 * vals.var(), 0.0, 1.0))
        a_term = float(np.count_nonzero(region)) / float(region.size)
    irr = contour_irregularity(region)
    s = cfg.w_depth * d_term + cfg.w_variance * v_term + cfg.w_area * a_term + cfg.w_contour * irr
    return Score(float(s), classify(float(s), cfg.eta1, cfg.eta2), d_term, v_term, a_term, irr)
