"""De-duplication and group split of the training photos (synthetic photos, and the real split files)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from datapath import test_data

from tools.train_detector.dataset import (
    Sample,
    dhash_bits,
    group_duplicates,
    label_path_for,
    load_samples,
    read_labels,
    read_split,
    split_by_group,
)

SPLITS = Path(__file__).resolve().parent.parent / "tools" / "train_detector" / "splits"


def photo(seed: int, w: int = 320, h: int = 240) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, (6, 8, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def write_set(root: Path, name: str, split: str, images: dict[str, np.ndarray]) -> None:
    (root / name / split / "images").mkdir(parents=True, exist_ok=True)
    (root / name / split / "labels").mkdir(parents=True, exist_ok=True)
    for stem, im in images.items():
        cv2.imwrite(str(root / name / split / "images" / f"{stem}.jpg"), im)
        (root / name / split / "labels" / f"{stem}.txt").write_text("0 0.5 0.5 0.2 0.1")


def test_mirrored_and_resized_copies_across_sets_share_a_group(tmp_path: Path) -> None:
    a, b, c = photo(1), photo(2), photo(3)
    write_set(tmp_path, "pothole_images", "train", {"a": cv2.resize(a, (320, 320)), "b": b})
    write_set(tmp_path, "pothole_images_odbl", "valid", {"a_mirror": cv2.flip(a, 1), "c": c})
    samples = load_samples(tmp_path)
    groups = dict(zip([s.rel for s in samples], group_duplicates(samples, tmp_path), strict=True))
    assert groups["pothole_images/train/images/a.jpg"] == groups["pothole_images_odbl/valid/images/a_mirror.jpg"]
    assert len(set(groups.values())) == 3


def test_near_duplicates_csv_groups_are_joined(tmp_path: Path) -> None:
    write_set(tmp_path, "pothole_images", "train", {"x": photo(4)})
    write_set(tmp_path, "pothole_images", "test", {"y": photo(5)})
    (tmp_path / "pothole_images" / "near_duplicates.csv").write_text(
        "split,image,group,group_size,group_splits,nearest_other,nearest_dhash_distance,nearest_is_mirror\n"
        "train,x.jpg,7,2,test+train,test/y.jpg,50,0\ntest,y.jpg,7,2,test+train,train/x.jpg,50,0\n"
    )
    samples = load_samples(tmp_path)
    g = group_duplicates(samples, tmp_path)
    assert g[0] == g[1]


def test_split_keeps_groups_whole_and_is_seeded() -> None:
    empty = np.zeros((0, 4), np.float32)
    samples = [
        Sample(f"s/{i:02d}.jpg", Path(f"{i}.jpg"), Path(f"{i}.txt"), empty, np.zeros(0, np.int64)) for i in range(40)
    ]
    groups = [i // 2 for i in range(40)]  # pairs
    parts = split_by_group(samples, groups, seed=3, test_fraction=0.2, valid_fraction=0.1)
    where = {s.rel: name for name, items in parts.items() for s in items}
    for i in range(0, 40, 2):
        assert where[samples[i].rel] == where[samples[i + 1].rel]
    again = split_by_group(samples, groups, seed=3, test_fraction=0.2, valid_fraction=0.1)
    assert [s.rel for s in again["test"]] == [s.rel for s in parts["test"]]
    assert len(parts["test"]) == 8


def test_bad_label_lines_name_the_file_and_line(tmp_path: Path) -> None:
    p = tmp_path / "l.txt"
    p.write_text("0 0.5 0.5 0.1 0.1\n0 0.5 0.5 0.1")
    with pytest.raises(ValueError, match=r"l.txt:2: expected 5 fields"):
        read_labels(p)
    assert label_path_for(Path("/d/set/train/images/a.jpg")) == Path("/d/set/train/labels/a.txt")


def test_no_test_photo_has_a_twin_in_training() -> None:
    """The shipped split: every test photo is > 30 dHash bits (mirror tried) from every photo the shipped model
    was trained on (train and valid)."""
    root = test_data("pothole_images")
    root = root.parent
    test = read_split(SPLITS / "test.txt")
    train = read_split(SPLITS / "train.txt") + read_split(SPLITS / "valid.txt")
    assert len(test) > 100 and len(train) > 700 and not set(test) & set(train)

    def hashes(rels: list[str]) -> tuple[np.ndarray, np.ndarray]:
        ims = [cv2.imread(str(root / r), cv2.IMREAD_GRAYSCALE) for r in rels]
        return (
            np.array([dhash_bits(i) for i in ims], np.int32),
            np.array([dhash_bits(cv2.flip(i, 1)) for i in ims], np.int32),
        )

    te, te_m = hashes(test)
    tr, _ = hashes(train)
    d = te.sum(1)[:, None] + tr.sum(1)[None, :] - 2 * te @ tr.T
    d_m = te_m.sum(1)[:, None] + tr.sum(1)[None, :] - 2 * te_m @ tr.T
    assert int(np.minimum(d, d_m).min()) > 30
