"""Training augmentation on letterboxed images with pixel xyxy boxes: mosaic, flips, scale/translate,
colour (HSV gain) and blur (Gaussian or motion). All randomness comes from the numpy Generator passed in."""

from __future__ import annotations

import cv2
import numpy as np

PAD = 114


def letterbox_square(image: np.ndarray, boxes_norm: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize keeping the aspect ratio onto a size x size grey canvas; boxes normalised cxcywh -> pixel xyxy."""
    h, w = image.shape[:2]
    r = min(size / w, size / h)
    nw, nh = round(w * r), round(h * r)
    canvas = np.full((size, size, 3), PAD, np.uint8)
    dx, dy = (size - nw) // 2, (size - nh) // 2
    interp = cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR
    canvas[dy : dy + nh, dx : dx + nw] = cv2.resize(image, (nw, nh), interpolation=interp)
    b = boxes_norm.astype(np.float32).reshape(-1, 4)
    xyxy = np.stack(
        [
            (b[:, 0] - b[:, 2] / 2) * nw + dx,
            (b[:, 1] - b[:, 3] / 2) * nh + dy,
            (b[:, 0] + b[:, 2] / 2) * nw + dx,
            (b[:, 1] + b[:, 3] / 2) * nh + dy,
        ],
        1,
    )
    return canvas, xyxy.reshape(-1, 4)


def hflip(image: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = image.shape[1]
    out = boxes.copy()
    out[:, 0], out[:, 2] = w - boxes[:, 2], w - boxes[:, 0]
    return np.ascontiguousarray(image[:, ::-1]), out


def _clip_filter(boxes: np.ndarray, before: np.ndarray, size: int, min_side: float = 2.0) -> np.ndarray:
    """Clip to the image; keep boxes with >= 25 % of their area left and sides >= min_side px."""
    clipped = boxes.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(0, size)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(0, size)
    w = clipped[:, 2] - clipped[:, 0]
    h = clipped[:, 3] - clipped[:, 1]
    area0 = (before[:, 2] - before[:, 0]) * (before[:, 3] - before[:, 1])
    keep = (w >= min_side) & (h >= min_side) & (w * h >= 0.25 * np.maximum(area0, 1e-6))
    return clipped[keep]


def random_affine(
    image: np.ndarray,
    boxes: np.ndarray,
    rng: np.random.Generator,
    out_size: int,
    scale: tuple[float, float],
    translate: float,
    centre: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Scale by a random factor about ``centre`` (default: the image centre), shift randomly, crop to out_size."""
    h, w = image.shape[:2]
    cx, cy = centre if centre is not None else (w / 2, h / 2)
    s = float(rng.uniform(*scale))
    tx = out_size / 2 + float(rng.uniform(-translate, translate)) * out_size
    ty = out_size / 2 + float(rng.uniform(-translate, translate)) * out_size
    M = np.array([[s, 0, tx - s * cx], [0, s, ty - s * cy]], np.float32)
    out = cv2.warpAffine(image, M, (out_size, out_size), flags=cv2.INTER_LINEAR, borderValue=(PAD, PAD, PAD))
    if len(boxes) == 0:
        return out, boxes.reshape(0, 4)
    moved = boxes * s
    moved[:, [0, 2]] += M[0, 2]
    moved[:, [1, 3]] += M[1, 2]
    return out, _clip_filter(moved, moved, out_size)


def mosaic(
    items: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator, size: int
) -> tuple[np.ndarray, np.ndarray]:
    """Four size x size images around a random centre on a 2*size canvas (then scale it with random_affine)."""
    canvas = np.full((2 * size, 2 * size, 3), PAD, np.uint8)
    xc = int(rng.uniform(0.5 * size, 1.5 * size))
    yc = int(rng.uniform(0.5 * size, 1.5 * size))
    all_boxes: list[np.ndarray] = []
    for k, (im, bx) in enumerate(items[:4]):
        ox = xc - size if k in (0, 2) else xc
        oy = yc - size if k in (0, 1) else yc
        x0, y0 = max(ox, 0), max(oy, 0)
        x1, y1 = min(ox + size, 2 * size), min(oy + size, 2 * size)
        canvas[y0:y1, x0:x1] = im[y0 - oy : y1 - oy, x0 - ox : x1 - ox]
        if len(bx):
            moved = bx.copy()
            moved[:, [0, 2]] += ox
            moved[:, [1, 3]] += oy
            all_boxes.append(_clip_filter(moved, moved, 2 * size))
    boxes = np.concatenate(all_boxes) if all_boxes else np.zeros((0, 4), np.float32)
    return canvas, boxes.astype(np.float32)


def colour_jitter(image: np.ndarray, rng: np.random.Generator, h: float, s: float, v: float) -> np.ndarray:
    gains = rng.uniform(-1, 1, 3) * np.array([h, s, v]) + 1
    hue, sat, val = cv2.split(cv2.cvtColor(image, cv2.COLOR_BGR2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def blur(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gaussian blur or a horizontal/vertical motion blur of 3-9 px (a moving vehicle)."""
    k = int(rng.choice([3, 5, 7, 9]))
    if rng.random() < 0.5:
        return cv2.GaussianBlur(image, (k, k), 0)
    kernel = np.zeros((k, k), np.float32)
    if rng.random() < 0.5:
        kernel[k // 2, :] = 1.0 / k
    else:
        kernel[:, k // 2] = 1.0 / k
    return cv2.filter2D(image, -1, kernel)
