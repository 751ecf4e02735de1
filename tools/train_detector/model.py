"""A compact anchor-free detector in plain PyTorch (YOLOv8-style decoupled head, no DFL, ~1M parameters).

Backbone: strided 3x3 convs with small cross-stage blocks; neck: a light FPN+PAN over strides 8/16/32;
head per level: box branch (4 ltrb distances in strides, softplus) and class branch (logits).
``forward`` returns raw per-level maps for the loss; ``decode`` gives the exported layout
[B, 4 + nc, N]: cx, cy, w, h in input pixels, then sigmoid class scores (what YOLOv8 exports).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

STRIDES = (8, 16, 32)


class ConvBN(nn.Module):
    def __init__(self, c_in: int, c_out: int, k: int = 3, s: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.a = ConvBN(c, c, 3)
        self.b = ConvBN(c, c, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.b(self.a(x))


class CSPBlock(nn.Module):
    """C2f-like: split, n bottlenecks on one half, concatenate every stage, 1x1 fuse."""

    def __init__(self, c_in: int, c_out: int, n: int = 1) -> None:
        super().__init__()
        self.h = c_out // 2
        self.pre = ConvBN(c_in, 2 * self.h, 1)
        self.blocks = nn.ModuleList(Bottleneck(self.h) for _ in range(n))
        self.post = ConvBN((2 + n) * self.h, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = list(self.pre(x).chunk(2, 1))
        for blk in self.blocks:
            y.append(blk(y[-1]))
        return self.post(torch.cat(y, 1))


class SPPF(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.pre = ConvBN(c, c // 2, 1)
        self.post = ConvBN(c * 2, c, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pre(x)
        y1 = F.max_pool2d(x, 5, 1, 2)
        y2 = F.max_pool2d(y1, 5, 1, 2)
        y3 = F.max_pool2d(y2, 5, 1, 2)
        return self.post(torch.cat([x, y1, y2, y3], 1))


class Head(nn.Module):
    def __init__(self, c_in: int, nc: int, c_mid: int) -> None:
        super().__init__()
        self.box = nn.Sequential(ConvBN(c_in, c_mid), ConvBN(c_mid, c_mid), nn.Conv2d(c_mid, 4, 1))
        self.cls = nn.Sequential(ConvBN(c_in, c_mid), ConvBN(c_mid, c_mid), nn.Conv2d(c_mid, nc, 1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.box(x), self.cls(x)


class PotholeNet(nn.Module):
    """Input [B, 3, S, S] RGB in 0..1 (S divisible by 32)."""

    def __init__(self, nc: int = 1, width: tuple[int, int, int, int, int] = (16, 32, 64, 96, 128)) -> None:
        super().__init__()
        w0, w1, w2, w3, w4 = width
        self.nc = nc
        self.stem = ConvBN(3, w0, 3, 2)  # /2
        self.s1 = nn.Sequential(ConvBN(w0, w1, 3, 2), CSPBlock(w1, w1, 1))  # /4
        self.s2 = nn.Sequential(ConvBN(w1, w2, 3, 2), CSPBlock(w2, w2, 2))  # /8
        self.s3 = nn.Sequential(ConvBN(w2, w3, 3, 2), CSPBlock(w3, w3, 2))  # /16
        self.s4 = nn.Sequential(ConvBN(w3, w4, 3, 2), CSPBlock(w4, w4, 1), SPPF(w4))  # /32
        # top-down
        self.td4 = CSPBlock(w4 + w3, w3, 1)
        self.td3 = CSPBlock(w3 + w2, w2, 1)
        # bottom-up
        self.down3 = ConvBN(w2, w2, 3, 2)
        self.bu4 = CSPBlock(w2 + w3, w3, 1)
        self.down4 = ConvBN(w3, w3, 3, 2)
        self.bu5 = CSPBlock(w3 + w4, w4, 1)
        c_mid = max(32, w2)
        self.heads = nn.ModuleList([Head(w2, nc, c_mid), Head(w3, nc, c_mid), Head(w4, nc, c_mid)])
        self._init_bias()

    def _init_bias(self) -> None:
        for head in self.heads:
            assert isinstance(head, Head)
            cls_conv = head.cls[-1]
            assert isinstance(cls_conv, nn.Conv2d)
            assert cls_conv.bias is not None
            nn.init.constant_(cls_conv.bias, -4.5)
            box_conv = head.box[-1]
            assert isinstance(box_conv, nn.Conv2d)
            assert box_conv.bias is not None
            nn.init.constant_(box_conv.bias, 1.0)

    def forward(self, x: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        x = self.stem(x)
        x = self.s1(x)
        p3 = self.s2(x)
        p4 = self.s3(p3)
        p5 = self.s4(p4)
        t4 = self.td4(torch.cat([F.interpolate(p5, scale_factor=2.0, mode="nearest"), p4], 1))
        t3 = self.td3(torch.cat([F.interpolate(t4, scale_factor=2.0, mode="nearest"), p3], 1))
        b4 = self.bu4(torch.cat([self.down3(t3), t4], 1))
        b5 = self.bu5(torch.cat([self.down4(b4), p5], 1))
        return [head(f) for head, f in zip(self.heads, (t3, b4, b5), strict=True)]


def anchor_points(shapes: list[tuple[int, int]], device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell centres (N, 2) in input pixels and their strides (N,), level by level, row-major."""
    pts: list[torch.Tensor] = []
    strides: list[torch.Tensor] = []
    for (h, w), s in zip(shapes, STRIDES, strict=True):
        ys, xs = torch.meshgrid(
            torch.arange(h, device=device, dtype=torch.float32),
            torch.arange(w, device=device, dtype=torch.float32),
            indexing="ij",
        )
        pts.append(torch.stack([(xs.reshape(-1) + 0.5) * s, (ys.reshape(-1) + 0.5) * s], 1))
        strides.append(torch.full((h * w,), float(s), device=device))
    return torch.cat(pts), torch.cat(strides)


def flatten_outputs(
    outs: list[tuple[torch.Tensor, torch.Tensor]],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(ltrb distances in pixels [B, N, 4], class logits [B, N, nc], anchors [N, 2], strides [N])."""
    shapes = [(int(b.shape[2]), int(b.shape[3])) for b, _ in outs]
    anchors, strides = anchor_points(shapes, outs[0][0].device)
    box = torch.cat([b.flatten(2) for b, _ in outs], 2).transpose(1, 2)
    cls = torch.cat([c.flatten(2) for _, c in outs], 2).transpose(1, 2)
    ltrb = F.softplus(box) * strides[None, :, None]
    return ltrb, cls, anchors, strides


def ltrb_to_xyxy(ltrb: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    return torch.cat([anchors - ltrb[..., :2], anchors + ltrb[..., 2:]], -1)


class ExportWrapper(nn.Module):
    """The exported graph: image [1, 3, S, S] -> [1, 4 + nc, N] (cx, cy, w, h pixels; sigmoid scores)."""

    def __init__(self, net: PotholeNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ltrb, cls, anchors, _ = flatten_outputs(self.net(x))
        xyxy = ltrb_to_xyxy(ltrb, anchors)
        cxcy = (xyxy[..., :2] + xyxy[..., 2:]) / 2
        wh = xyxy[..., 2:] - xyxy[..., :2]
        return torch.cat([cxcy, wh, cls.sigmoid()], -1).transpose(1, 2)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
