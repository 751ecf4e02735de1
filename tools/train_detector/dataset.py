"""The two real YOLO photo sets, de-duplicated across both and split by duplicate group.

pothole_images (CC BY 4.0, 320x320, train/valid/test) and pothole_images_odbl (ODbL, original sizes,
train/valid) share photos and carry mirrored copies. Every image gets a perceptual hash (a 16x16 dHash of a
grey thumbnail, compared with its mirror too); images within ``max_bits`` of each other, and images that
share a group in pothole_images/near_duplicates.csv, are joined into one group (union-find). The split then
assigns whole groups, so no test photo has an identical or mirrored twin in training.
"""

from __future__ import annotations

import csv
import random
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

SETS = ("pothole_images", "pothole_images_odbl")
HASH_SIDE = 16


@dataclass(frozen=True)
class Sample:
    """One labelled photo: ``rel`` is its path relative to the data root; boxes are normalised cx, cy, w, h."""

    rel: str
    image: Path
    label: Path
    boxes: np.ndarray  # (K, 4) float32 normalised cx, cy, w, h
    classes: np.ndarray  # (K,) int64


def label_path_for(image: Path) -> Path:
    """YOLO convention: <split>/images/<name>.jpg -> <split>/labels/<name>.txt."""
    parts = list(image.parts)
    idx = len(parts) - 1 - parts[::-1].index("images")
    parts[idx] = "labels"
    return Path(*parts).with_suffix(".txt")


def read_labels(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """YOLO label file -> (boxes (K, 4) normalised cx cy w h, classes (K,)). A bad line raises ValueError."""
    boxes: list[list[float]] = []
    classes: list[int] = []
    if path.exists():
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != 5:
                raise ValueError(f"{path}:{lineno}: expected 5 fields 'class cx cy w h', got {len(fields)}")
            try:
                cls = int(fields[0])
                vals = [float(v) for v in fields[1:]]
            except ValueError as exc:
                raise ValueError(f"{path}:{lineno}: not a number: {exc}") from None
            classes.append(cls)
            boxes.append(vals)
    return np.array(boxes, np.float32).reshape(-1, 4), np.array(classes, np.int64)


def load_samples(root: Path, sets: tuple[str, ...] = SETS) -> list[Sample]:
    out: list[Sample] = []
    for name in sets:
        for image in sorted((root / name).glob("*/images/*.jpg")):
            label = label_path_for(image)
            boxes, classes = read_labels(label)
            out.append(Sample(str(image.relative_to(root)), image, label, boxes, classes))
    return out


def dhash_bits(image: np.ndarray) -> np.ndarray:
    """256-bit difference hash of a BGR or grey image (horizontal gradients of a 17x16 thumbnail)."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    thumb = cv2.resize(grey, (HASH_SIDE + 1, HASH_SIDE), interpolation=cv2.INTER_AREA).astype(np.int16)
    return (thumb[:, 1:] > thumb[:, :-1]).reshape(-1)


def mirror_pair_hashes(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hash of the image and of its mirror image."""
    return dhash_bits(image), dhash_bits(cv2.flip(image, 1))


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def group_duplicates(samples: list[Sample], root: Path, max_bits: int = 30) -> list[int]:
    """A group id per sample: identical or mirrored photos (either set) share one."""
    n = len(samples)
    plain = np.zeros((n, HASH_SIDE * HASH_SIDE), bool)
    mirrored = np.zeros_like(plain)
    for i, s in enumerate(samples):
        im = cv2.imread(str(s.image), cv2.IMREAD_GRAYSCALE)
        if im is None:
            raise ValueError(f"{s.image}: not a readable image")
        plain[i], mirrored[i] = mirror_pair_hashes(im)
    p = plain.astype(np.int32)
    m = mirrored.astype(np.int32)
    bits = p.shape[1]
    # Hamming distances via dot products: d(a, b) = |a| + |b| - 2 a.b
    pp = p.sum(1)
    mm = m.sum(1)
    d_plain = pp[:, None] + pp[None, :] - 2 * p @ p.T
    d_mirror = pp[:, None] + mm[None, :] - 2 * p @ m.T
    dist = np.minimum(d_plain, d_mirror)
    assert dist.max() <= bits
    uf = _UnionFind(n)
    ii, jj = np.nonzero(np.triu(dist <= max_bits, 1))
    for a, b in zip(ii.tolist(), jj.tolist(), strict=True):
        uf.union(a, b)
    csv_path = root / "pothole_images" / "near_duplicates.csv"
    if csv_path.exists():
        index = {s.rel: i for i, s in enumerate(samples)}
        first_of_group: dict[str, int] = {}
        with csv_path.open(newline="") as fh:
            for row in csv.DictReader(fh):
                rel = f"pothole_images/{row['split']}/images/{row['image']}"
                if rel not in index:
                    continue
                g = row["group"]
                if g in first_of_group:
                    uf.union(first_of_group[g], index[rel])
                else:
                    first_of_group[g] = index[rel]
    return [uf.find(i) for i in range(n)]


def split_by_group(
    samples: list[Sample], groups: list[int], seed: int, test_fraction: float, valid_fraction: float
) -> dict[str, list[Sample]]:
    """Seeded split of whole groups into train / valid / test (fractions of images, approximately)."""
    members: dict[int, list[int]] = {}
    for i, g in enumerate(groups):
        members.setdefault(g, []).append(i)
    keys = sorted(members)
    random.Random(seed).shuffle(keys)
    n = len(samples)
    out: dict[str, list[Sample]] = {"test": [], "valid": [], "train": []}
    for g in keys:
        idx = members[g]
        if len(out["test"]) < test_fraction * n:
            part = "test"
        elif len(out["valid"]) < valid_fraction * n:
            part = "valid"
        else:
            part = "train"
        out[part].extend(samples[i] for i in idx)
    for part in out:
        out[part].sort(key=lambda s: s.rel)
    return out


def write_split(path: Path, samples: list[Sample], note: str) -> None:
    """One image path (relative to the data root) per line, after '#' comment lines."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# {line}" for line in note.splitlines()] + [s.rel for s in samples]
    path.write_text("\n".join(lines) + "\n")


def read_split(path: Path) -> list[str]:
    return [ln.strip() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
