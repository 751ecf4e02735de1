"""Bright paint (lane lines, dashes, arrows) in a grey image: brighter than the local median (a wide window) by
``dn`` grey levels, large connected parts only (asphalt texture makes specks), grown
by the flow's patch so the cells whose flow patches straddle the paint's edge go too. Along a line the flow has
no texture to hold on to (the aperture problem), and the road's motion runs along the lines: the error looks
like parallax. Such cells take no part in motion depth."""

from __future__ import annotations

import cv2
import numpy as np

KERNEL_PX = 80  # full-resolution pixels: wider than a 150 mm line at 4 m ahead of the camera (~37 px at f 1000)
MIN_AREA_PX = 160  # full-resolution pixels


def paint_mask(gray: np.ndarray, dn: float, scale: float = 1.0, grow_px: float = 8.0) -> np.ndarray:
    """(h, w) bool mask of paint in ``gray`` (an image at ``scale`` cells per full-resolution pixel)."""
    k = max(3, round(KERNEL_PX * scale) | 1)
    g = np.ascontiguousarray(gray, dtype=np.uint8)
    local = cv2.medianBlur(g, k)  # the asphalt around (a median: its texture does not lift it)
    bright = np.asarray(cv2.subtract(g, local) > dn, dtype=np.uint8)
    opened = cv2.morphologyEx(bright, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))  # texture specks out
    n, labels, st, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    big = np.zeros(n, np.uint8)
    big[1:] = st[1:, cv2.CC_STAT_AREA] >= MIN_AREA_PX * scale * scale
    mask = big[labels]
    r = max(1, round(grow_px * scale))
    return np.asarray(cv2.dilate(mask, np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool))
