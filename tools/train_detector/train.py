"""Train the compact pothole detector from scratch on CPU (seeded; all settings in config.toml).

    nice -n 19 .venv/bin/python -m tools.train_detector.train --config tools/train_detector/config.toml

Writes the de-duplicated group split (splits/{train,valid,test}.txt), checkpoints and a log under out_dir,
and exports the EMA weights to ONNX (out_dir/pothole-det.onnx) at the end.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tools.train_detector import augment
from tools.train_detector.dataset import Sample, group_duplicates, load_samples, split_by_group, write_split

log = logging.getLogger("tools.train_detector")
REPO = Path(__file__).resolve().parent.parent.parent


def resolve(path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else (REPO / p).resolve()


def prepare_splits(cfg: dict[str, Any]) -> dict[str, list[Sample]]:
    root = resolve(cfg["data_root"])
    samples = load_samples(root, tuple(cfg["sets"]))
    if not samples:
        raise SystemExit(f"no images found under {root} for sets {cfg['sets']}")
    groups = group_duplicates(samples, root, cfg["split"]["max_hash_bits"])
    parts = split_by_group(samples, groups, cfg["seed"], cfg["split"]["test_fraction"], cfg["split"]["valid_fraction"])
    ngroups = len(set(groups))
    note = (
        f"de-duplicated group split of {', '.join(cfg['sets'])} (paths relative to the data root)\n"
        f"seed {cfg['seed']}; {len(samples)} images in {ngroups} duplicate groups "
        f"(dHash <= {cfg['split']['max_hash_bits']} bits with mirror, plus near_duplicates.csv groups)"
    )
    for name, items in parts.items():
        write_split(resolve(cfg["splits_dir"]) / f"{name}.txt", items, f"{name}: {len(items)} images\n{note}")
    log.info("split: %d images, %d groups -> %s", len(samples), ngroups, {k: len(v) for k, v in parts.items()})
    return parts


class TrainSet:
    """Letterboxed images cached in memory; ``batch`` draws an augmented batch."""

    def __init__(self, samples: list[Sample], size: int, aug: dict[str, Any]) -> None:
        self.size = size
        self.aug = aug
        self.items: list[tuple[np.ndarray, np.ndarray]] = []
        for s in samples:
            im = cv2.imread(str(s.image), cv2.IMREAD_COLOR)
            if im is None:
                raise SystemExit(f"{s.image}: not a readable image")
            self.items.append(augment.letterbox_square(im, s.boxes, size))

    def __len__(self) -> int:
        return len(self.items)

    def sample(self, i: int, rng: np.random.Generator, use_mosaic: bool) -> tuple[np.ndarray, np.ndarray]:
        a = self.aug
        if use_mosaic and rng.random() < a["mosaic"]:
            picks = [i, *rng.integers(0, len(self.items), 3).tolist()]
            img, boxes = augment.mosaic([self.items[k] for k in picks], rng, self.size)
            lo, hi = a["scale"]
            img, boxes = augment.random_affine(img, boxes, rng, self.size, (0.5 * lo, 0.5 * hi), a["translate"])
        else:
            img, boxes = self.items[i]
            img, boxes = augment.random_affine(img, boxes, rng, self.size, tuple(a["scale"]), a["translate"])
        if rng.random() < a["flip"]:
            img, boxes = augment.hflip(img, boxes)
        img = augment.colour_jitter(img, rng, *a["hsv"])
        if rng.random() < a["blur"]:
            img = augment.blur(img, rng)
        return img, boxes


def to_tensor(images: list[np.ndarray]) -> Any:
    import torch

    arr = np.stack([im[:, :, ::-1] for im in images]).astype(np.float32) / 255.0  # BGR -> RGB
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(0, 3, 1, 2)))


def train(cfg: dict[str, Any], out_dir: Path, samples: list[Sample], max_images: int | None = None) -> Path:
    """Train and export; returns the ONNX path. ``max_images`` limits the set (for the quick test)."""
    import torch

    from tools.train_detector.export import export_onnx
    from tools.train_detector.loss import detection_loss
    from tools.train_detector.model import PotholeNet, count_parameters, flatten_outputs

    t_cfg = cfg["train"]
    torch.manual_seed(cfg["seed"])
    torch.set_num_threads(int(t_cfg["threads"]))
    rng = np.random.default_rng(cfg["seed"])
    size = int(t_cfg["input_size"])
    data = TrainSet(samples[:max_images] if max_images else samples, size, cfg["augment"])
    net = PotholeNet(nc=1)
    ema = copy.deepcopy(net).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for name, p in net.named_parameters():
        (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": t_cfg["weight_decay"]}, {"params": no_decay, "weight_decay": 0.0}],
        lr=t_cfg["lr"],
        betas=(0.9, 0.999),
    )
    epochs = int(t_cfg["epochs"])
    batch = int(t_cfg["batch"])
    steps_per_epoch = max(1, math.ceil(len(data) / batch))
    max_s = float(t_cfg["max_minutes"]) * 60.0
    out_dir.mkdir(parents=True, exist_ok=True)
    log.info(
        "model: %d parameters; %d training images, %d steps/epoch", count_parameters(net), len(data), steps_per_epoch
    )
    t0 = time.monotonic()
    updates = 0
    stopped_by = "epochs"
    close_fraction = float(t_cfg["close_mosaic_epochs"]) / epochs
    epoch_s = 0.0
    # One background thread draws the augmented batches (cv2 releases the GIL), one batch ahead of the
    # optimiser; it alone uses ``rng`` during an epoch, so the draw order stays the same as without it.
    prefetch = ThreadPoolExecutor(max_workers=1)
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(len(data))
        # Mosaic closes for the last close_mosaic_epochs of the schedule, or of the time cap when the cap
        # will end training first (the estimate uses the last epoch's duration).
        epoch_start = time.monotonic()
        elapsed = epoch_start - t0
        ahead = max((epoch + 1) / epochs, (elapsed + epoch_s) / max_s)
        use_mosaic = ahead <= 1.0 - close_fraction
        sums = {"box": 0.0, "cls": 0.0}

        def draw(step: int, order: np.ndarray = order, use_mosaic: bool = use_mosaic) -> list[Any]:
            idx = order[step * batch : (step + 1) * batch]
            return [data.sample(int(i), rng, use_mosaic) for i in idx]

        pending = prefetch.submit(draw, 0)
        for step in range(steps_per_epoch):
            elapsed = time.monotonic() - t0
            progress = max((epoch + step / steps_per_epoch) / epochs, elapsed / max_s)
            warm = min(1.0, (epoch + step / steps_per_epoch) / max(t_cfg["warmup_epochs"], 1e-9))
            lr = t_cfg["lr"] * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))
            for g in opt.param_groups:
                g["lr"] = lr
            drawn = pending.result()
            if step + 1 < steps_per_epoch:
                pending = prefetch.submit(draw, step + 1)
            x = to_tensor([d[0] for d in drawn])
            targets = [
                (torch.from_numpy(d[1].astype(np.float32)).reshape(-1, 4), torch.zeros(len(d[1]), dtype=torch.long))
                for d in drawn
            ]
            ltrb, logits, anchors, _ = flatten_outputs(net(x))
            loss, parts = detection_loss(ltrb, logits, anchors, targets, t_cfg["box_gain"], t_cfg["cls_gain"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            updates += 1
            d = t_cfg["ema_decay"] * (1 - math.exp(-updates / 200.0))
            with torch.no_grad():
                msd = net.state_dict()
                for k, v in ema.state_dict().items():
                    if v.dtype.is_floating_point:
                        v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
                    else:
                        v.copy_(msd[k])
            for k in sums:
                sums[k] += parts[k]
        epoch_s = time.monotonic() - epoch_start
        elapsed = time.monotonic() - t0
        log.info(
            "epoch %d/%d: box %.4f cls %.4f lr %.5f mosaic %s, %.1f min",
            epoch + 1,
            epochs,
            sums["box"] / steps_per_epoch,
            sums["cls"] / steps_per_epoch,
            lr,
            use_mosaic,
            elapsed / 60,
        )
        torch.save({"ema": ema.state_dict(), "epoch": epoch + 1}, out_dir / "last.pt")
        if elapsed >= max_s:
            stopped_by = f"time cap ({t_cfg['max_minutes']} min)"
            break
    prefetch.shutdown()
    log.info("training ended by %s after %.1f min", stopped_by, (time.monotonic() - t0) / 60)
    onnx_path = out_dir / "pothole-det.onnx"
    export_onnx(ema, onnx_path, size)
    (out_dir / "train_summary.json").write_text(
        json.dumps(
            {
                "stopped_by": stopped_by,
                "minutes": round((time.monotonic() - t0) / 60, 2),
                "updates": updates,
                "images": len(data),
                "parameters": count_parameters(net),
                "seed": cfg["seed"],
            },
            indent=2,
        )
    )
    return onnx_path


def training_samples(cfg: dict[str, Any], parts: dict[str, list[Sample]]) -> list[Sample]:
    """The samples of the splits named by ``[train].train_on`` (default: train only); the test split never."""
    train_on = list(cfg["train"].get("train_on", ["train"]))
    if not train_on or not set(train_on) <= {"train", "valid"}:
        raise SystemExit(f"[train].train_on = {train_on}: only the 'train' and 'valid' splits may be trained on")
    return [s for name in train_on for s in parts.get(name, [])]


def load_train_config(path: Path) -> dict[str, Any]:
    with path.open("rb") as fh:
        return tomllib.load(fh)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.train_detector.train", description=__doc__)
    parser.add_argument("--config", type=Path, default=Path(__file__).with_name("config.toml"))
    parser.add_argument("--split-only", action="store_true", help="write the split files and stop")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load_train_config(args.config)
    parts = prepare_splits(cfg)
    if args.split_only:
        return 0
    onnx_path = train(cfg, resolve(cfg["out_dir"]), training_samples(cfg, parts))
    log.info("exported %s", onnx_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
