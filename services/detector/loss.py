"""The YOLOv3 loss: anchor assignment, box regression, objectness with ignore, class scores.

For each ground-truth box the best of the nine anchors by shape IoU picks the scale and the
anchor (YOLOv3), and so does every other anchor whose width and height are both within a
factor ``multi_anchor_ratio`` of the box's (YOLOv4/v5-style multi-anchor positives: several
positives per target converge faster on a small compute budget; 1.0 gives plain YOLOv3);
the grid cell holding the box centre is responsible at each scale. Terms (summed, divided by the
batch size, as in darknet):

* box: BCE of sigmoid(tx, ty) against the centre offset in the cell, squared error of
  (tw, th) against log(w / anchor_w, h / anchor_h), weighted by (2 - w h / image area);
* objectness: BCE for every anchor position, target 1 at responsible anchors, 0 elsewhere,
  except predictions whose decoded box overlaps any ground truth (or an *ignore* box, a
  target drawn but lost in noise) with IoU > ``ignore_iou``, which get no objectness loss;
* class: independent BCE per class (YOLOv3's multi-label scores) at responsible anchors.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from services.detector.model import STRIDES

__all__ = ["box_iou", "yolo_loss"]


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU matrix (N, M) of x1y1x2y2 boxes a (N, 4) and b (M, 4)."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)


def _wh_iou(wh: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    inter = torch.minimum(wh[:, None], anchors[None]).prod(-1)
    return inter / (wh.prod(-1)[:, None] + anchors.prod(-1)[None] - inter)


def yolo_loss(preds: list[torch.Tensor], targets: torch.Tensor, anchors: torch.Tensor,
              ignore: torch.Tensor | None = None, n_classes: int = 3, ignore_iou: float = 0.5,
              box_weight: float = 2.0, multi_anchor_ratio: float = 2.0) -> tuple[torch.Tensor, dict[str, float]]:
    """YOLOv3 loss.

    Parameters
    ----------
    preds : three raw head outputs, strides (8, 16, 32), each (N, 3*(5+C), H, W).
    targets : (M, 6) float rows ``[image_index, class_id, x1, y1, x2, y2]``, input pixels.
    anchors : (9, 2) anchor (w, h) in input pixels, three per scale, small to large.
    ignore : (K, 5) rows ``[image_index, x1, y1, x2, y2]``: drawn but undetectable targets.

    Returns
    -------
    loss : scalar tensor; parts : dict of the box / obj / cls terms (floats).
    """
    n = preds[0].shape[0]
    device = preds[0].device
    in_h, in_w = preds[0].shape[2] * STRIDES[0], preds[0].shape[3] * STRIDES[0]
    area = float(in_h * in_w)
    wh = (targets[:, 4:6] - targets[:, 2:4]).clamp(min=1.0)
    cxy = 0.5 * (targets[:, 2:4] + targets[:, 4:6])
    # positives: the best of the nine anchors by shape IoU (YOLOv3), plus every other anchor whose
    # shape is within a factor ``multi_anchor_ratio`` in width and height (more positives per
    # target: faster convergence on a small compute budget)
    if len(targets):
        best = _wh_iou(wh, anchors).argmax(1)
        ratio = torch.maximum(wh[:, None] / anchors[None], anchors[None] / wh[:, None]).amax(-1)  # (M, 9)
        pos = ratio < multi_anchor_ratio
        pos[torch.arange(len(targets)), best] = True
    else:
        pos = torch.zeros((0, 9), dtype=torch.bool)
    all_boxes = targets[:, [0, 2, 3, 4, 5]]
    if ignore is not None and len(ignore):
        all_boxes = torch.cat([all_boxes, ignore], 0)
    # ground truth and ignore boxes per image, padded to (N, G, 4) with empty boxes
    counts = torch.bincount(all_boxes[:, 0].long(), minlength=n) if len(all_boxes) else torch.zeros(n, dtype=torch.long)
    g_max = int(counts.max()) if len(all_boxes) else 0
    gt_pad = torch.zeros((n, g_max, 4), device=device)
    if g_max:
        order = torch.argsort(all_boxes[:, 0], stable=True)
        ab = all_boxes[order]
        img = ab[:, 0].long()
        start = torch.cumsum(counts, 0) - counts
        slot = torch.arange(len(ab), device=device) - start[img]
        gt_pad[img, slot] = ab[:, 1:]
    else:
        gt_pad = gt_pad[:0]
    l_box = torch.zeros((), device=device)
    l_obj = torch.zeros((), device=device)
    l_cls = torch.zeros((), device=device)
    for s, (p, stride) in enumerate(zip(preds, STRIDES)):
        _, _, gh, gw = p.shape
        p = p.view(n, 3, 5 + n_classes, gh, gw).permute(0, 1, 3, 4, 2)  # (N, 3, H, W, 5+C)
        anc = anchors[3 * s:3 * s + 3]
        # decoded predictions for the ignore mask
        with torch.no_grad():
            gy, gx = torch.meshgrid(torch.arange(gh, device=device), torch.arange(gw, device=device), indexing="ij")
            px = (torch.sigmoid(p[..., 0]) + gx) * stride
            py = (torch.sigmoid(p[..., 1]) + gy) * stride
            pw = torch.exp(p[..., 2].clamp(max=8)) * anc[:, 0].view(1, 3, 1, 1)
            ph = torch.exp(p[..., 3].clamp(max=8)) * anc[:, 1].view(1, 3, 1, 1)
            pbox = torch.stack([px - pw / 2, py - ph / 2, px + pw / 2, py + ph / 2], -1)
            noobj = torch.ones(p.shape[:4], dtype=torch.bool, device=device)
            if len(gt_pad):
                flat = pbox.reshape(n, -1, 1, 4)
                lt = torch.maximum(flat[..., :2], gt_pad[:, None, :, :2])
                rb = torch.minimum(flat[..., 2:], gt_pad[:, None, :, 2:])
                inter = (rb - lt).clamp(min=0).prod(-1)
                a_p = (flat[..., 2:] - flat[..., :2]).prod(-1)
                a_g = (gt_pad[:, None, :, 2:] - gt_pad[:, None, :, :2]).prod(-1)
                iou = (inter / (a_p + a_g - inter + 1e-9)).amax(-1)  # (N, P)
                noobj = (iou <= ignore_iou).view(p.shape[:4])
        obj_t = torch.zeros(p.shape[:4], device=device)
        ti, a = torch.nonzero(pos[:, 3 * s:3 * s + 3], as_tuple=True)
        if len(ti):
            t = targets[ti]
            b = t[:, 0].long()
            cx, cy = cxy[ti, 0] / stride, cxy[ti, 1] / stride
            gi = cx.long().clamp(0, gw - 1)
            gj = cy.long().clamp(0, gh - 1)
            ps = p[b, a, gj, gi]  # (m, 5+C)
            w_box = 2.0 - (wh[ti, 0] * wh[ti, 1]) / area
            txy = torch.stack([cx - gi, cy - gj], 1).clamp(1e-4, 1 - 1e-4)
            l_xy = F.binary_cross_entropy_with_logits(ps[:, :2], txy, reduction="none").sum(1)
            twh = torch.log(wh[ti] / anc[a])
            l_wh = ((ps[:, 2:4] - twh) ** 2).sum(1)
            l_box = l_box + (w_box * (l_xy + l_wh)).sum()
            cls_t = F.one_hot(t[:, 1].long(), n_classes).float()
            l_cls = l_cls + F.binary_cross_entropy_with_logits(ps[:, 5:], cls_t, reduction="sum")
            obj_t[b, a, gj, gi] = 1.0
            noobj[b, a, gj, gi] = True  # responsible anchors always count
        l_obj = l_obj + (F.binary_cross_entropy_with_logits(p[..., 4], obj_t, reduction="none") * noobj).sum()
    loss = (box_weight * l_box + l_obj + l_cls) / n
    return loss, {"box": float(l_box.detach()) / n, "obj": float(l_obj.detach()) / n,
                  "cls": float(l_cls.detach()) / n}
