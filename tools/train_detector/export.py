"""Export a trained PotholeNet to ONNX with the YOLOv8 output layout [1, 4 + nc, N]."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def export_onnx(net: Any, path: Path, input_size: int, opset: int = 17) -> Path:
    """Write ``net`` (a PotholeNet, eval mode) to ``path``: input "images" [1, 3, S, S] RGB 0..1,
    output "output0" [1, 4 + nc, N] (cx, cy, w, h in input pixels, then class scores)."""
    import warnings

    import torch

    from tools.train_detector.model import ExportWrapper

    wrapper = ExportWrapper(net).eval()
    dummy = torch.zeros(1, 3, input_size, input_size)
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on the fixed anchor grid (fixed input size)
        torch.onnx.export(
            wrapper,
            (dummy,),
            str(path),
            input_names=["images"],
            output_names=["output0"],
            opset_version=opset,
            dynamo=False,
        )
    return path


def export_checkpoint(checkpoint: Path, out: Path, input_size: int = 320) -> Path:
    """Export the EMA weights of a train.py checkpoint (last.pt)."""
    import torch

    from tools.train_detector.model import PotholeNet

    state = torch.load(str(checkpoint), map_location="cpu", weights_only=True)
    net = PotholeNet(nc=1)
    net.load_state_dict(state["ema"])
    return export_onnx(net.eval(), out, input_size)


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m tools.train_detector.export")
    parser.add_argument("--checkpoint", type=Path, default=Path("build/train_detector/last.pt"))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--input-size", type=int, default=320)
    args = parser.parse_args(argv)
    print(export_checkpoint(args.checkpoint, args.out, args.input_size))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
