"""Task-aligned assignment (as in YOLOv8/TOOD) and the detection loss: BCE on IoU-aware class targets plus a
GIoU box loss on the assigned cells."""

from __future__ import annotations

import torch
from torch.nn import functional as F  # noqa: N812


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of xyxy boxes a [M, 4] with b [N, 4] -> [M, N]."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)


def giou_pairwise(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """GIoU of matched xyxy boxes a [K, 4], b [K, 4] -> [K]."""
    lt = torch.maximum(a[:, :2], b[:, :2])
    rb = torch.minimum(a[:, 2:], b[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    union = area_a + area_b - inter + 1e-9
    hull = (torch.maximum(a[:, 2:], b[:, 2:]) - torch.minimum(a[:, :2], b[:, :2])).clamp(min=0).prod(-1) + 1e-9
    return inter / union - (hull - union) / hull


def assign(
    pred_boxes: torch.Tensor,
    pred_scores: torch.Tensor,
    anchors: torch.Tensor,
    gt: torch.Tensor,
    gt_cls: torch.Tensor,
    nc: int,
    topk: int = 10,
    alpha: float = 0.5,
    beta: float = 6.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One image. pred_boxes [N, 4], pred_scores [N, nc] (probabilities), gt [M, 4] -> (fg mask [N],
    target boxes [N, 4], target scores [N, nc])."""
    n = anchors.shape[0]
    if gt.shape[0] == 0:
        return (torch.zeros(n, dtype=torch.bool), torch.zeros(n, 4), torch.zeros(n, nc))
    in_box = (
        (anchors[None, :, 0] > gt[:, None, 0])
        & (anchors[None, :, 0] < gt[:, None, 2])
        & (anchors[None, :, 1] > gt[:, None, 1])
        & (anchors[None, :, 1] < gt[:, None, 3])
    )
    iou = box_iou(gt, pred_boxes).clamp(min=0)
    score = pred_scores[:, gt_cls].T  # [M, N]
    align = score.pow(alpha) * iou.pow(beta) * in_box
    k = min(topk, n)
    top_idx = align.topk(k, dim=1).indices
    cand = torch.zeros_like(in_box)
    cand.scatter_(1, top_idx, True)
    mask = cand & in_box
    # an anchor claimed by several boxes goes to the one it overlaps most
    multi = mask.sum(0) > 1
    if bool(multi.any()):
        best = iou.argmax(0)
        one = F.one_hot(best, gt.shape[0]).T.bool()
        mask = torch.where(multi[None, :], one & mask, mask)
    fg = mask.any(0)
    gt_idx = mask.float().argmax(0)
    t_boxes = gt[gt_idx]
    align = align * mask
    norm = (align * iou.amax(1, keepdim=True) / (align.amax(1, keepdim=True) + 1e-9)).amax(0)  # [N]
    t_scores = torch.zeros(n, nc)
    t_scores[torch.arange(n), gt_cls[gt_idx]] = norm
    t_scores = t_scores * fg[:, None]
    return fg, t_boxes, t_scores


def detection_loss(
    ltrb: torch.Tensor,
    logits: torch.Tensor,
    anchors: torch.Tensor,
    targets: list[tuple[torch.Tensor, torch.Tensor]],
    box_gain: float,
    cls_gain: float,
) -> tuple[torch.Tensor, dict[str, float]]:
    """ltrb [B, N, 4] pixel distances, logits [B, N, nc]; targets per image (xyxy [M, 4], classes [M])."""
    from tools.train_detector.model import ltrb_to_xyxy

    nc = logits.shape[-1]
    boxes = ltrb_to_xyxy(ltrb, anchors)
    probs = logits.detach().sigmoid()
    cls_t: list[torch.Tensor] = []
    box_losses: list[torch.Tensor] = []
    for b, (gt, gc) in enumerate(targets):
        fg, t_boxes, t_scores = assign(boxes[b].detach(), probs[b], anchors, gt, gc, nc)
        cls_t.append(t_scores)
        if bool(fg.any()):
            w = t_scores[fg].sum(-1)
            box_losses.append(((1.0 - giou_pairwise(boxes[b][fg], t_boxes[fg])) * w).sum())
    target_scores = torch.stack(cls_t)
    denom = target_scores.sum().clamp(min=1.0)
    loss_cls = F.binary_cross_entropy_with_logits(logits, target_scores, reduction="sum") / denom
    loss_box = torch.stack(box_losses).sum() / denom if box_losses else logits.sum() * 0
    total = (box_gain * loss_box + cls_gain * loss_cls) * len(targets)
    return total, {"box": float(loss_box.detach()), "cls": float(loss_cls.detach())}
