"""Training targets and losses of the 2D network: CenterNet-style centre heatmaps, box size
and offset, and Yolact's box-cropped mask loss on the assembled masks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from clutter_shape.segmentation.rgb.data import ViewImage
from clutter_shape.segmentation.rgb.network import assemble_masks

HEAD_STRIDE = 8
PROTO_STRIDE = 2


@dataclass(frozen=True, eq=False)
class Targets:
    heatmap: torch.Tensor
    """(B, C, H8, W8) Gaussian peaks at instance centres."""
    batch: torch.Tensor
    """(n,) image of each instance."""
    cell: torch.Tensor
    """(n, 2) int (row, column) of each instance's centre cell."""
    box: torch.Tensor
    """(n, 4) log width, log height (cells) and centre offset within the cell."""
    masks: torch.Tensor
    """(n, h2, w2) bool mask of each instance at the prototypes' resolution."""
    crops: torch.Tensor
    """(n, 4) int (y0, y1, x0, x1) of each instance's box at the prototypes' resolution."""


def build_targets(views: list[ViewImage], num_categories: int, min_pixels: int) -> Targets:
    height, width = views[0].labels.shape
    h8, w8 = height // HEAD_STRIDE, width // HEAD_STRIDE
    heatmap = np.zeros((len(views), num_categories, h8, w8), dtype=np.float32)
    ys, xs = np.mgrid[0:h8, 0:w8]
    batch, cells, boxes, masks, crops = [], [], [], [], []
    for b, view in enumerate(views):
        labels = view.labels
        coarse = labels[PROTO_STRIDE // 2 :: PROTO_STRIDE, PROTO_STRIDE // 2 :: PROTO_STRIDE]
        for inst in np.unique(labels[labels >= 0]):
            rows, cols = np.nonzero(labels == inst)
            if len(rows) < min_pixels:
                continue
            y0, y1, x0, x1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
            cy, cx = 0.5 * (y0 + y1) / HEAD_STRIDE, 0.5 * (x0 + x1) / HEAD_STRIDE
            cell_y, cell_x = min(int(cy), h8 - 1), min(int(cx), w8 - 1)
            box_h, box_w = (y1 - y0) / HEAD_STRIDE, (x1 - x0) / HEAD_STRIDE
            sigma_y, sigma_x = max(box_h / 6, 0.5), max(box_w / 6, 0.5)
            gauss = np.exp(-((ys - cell_y) ** 2) / (2 * sigma_y**2) - ((xs - cell_x) ** 2) / (2 * sigma_x**2))
            category = view.categories[int(inst)]
            heatmap[b, category] = np.maximum(heatmap[b, category], gauss)
            batch.append(b)
            cells.append((cell_y, cell_x))
            boxes.append((np.log(box_w), np.log(box_h), cx - cell_x, cy - cell_y))
            masks.append(torch.from_numpy(coarse == inst))
            pad = 2
            crops.append(
                (
                    max(y0 // PROTO_STRIDE - pad, 0),
                    min(y1 // PROTO_STRIDE + pad, coarse.shape[0]),
                    max(x0 // PROTO_STRIDE - pad, 0),
                    min(x1 // PROTO_STRIDE + pad, coarse.shape[1]),
                )
            )
    return Targets(
        heatmap=torch.from_numpy(heatmap),
        batch=torch.tensor(batch, dtype=torch.long),
        cell=torch.tensor(cells, dtype=torch.long).reshape(-1, 2),
        box=torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        masks=torch.stack(masks)
        if masks
        else torch.zeros((0, height // PROTO_STRIDE, width // PROTO_STRIDE), dtype=torch.bool),
        crops=torch.tensor(crops, dtype=torch.long).reshape(-1, 4),
    )


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, normalised by the number of centres."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    positive = target >= 1.0 - 1e-6
    pos = -((1 - p) ** 2 * torch.log(p))[positive].sum()
    neg = -((1 - target) ** 4 * p**2 * torch.log(1 - p))[~positive].sum()
    return (pos + neg) / positive.sum().clamp_min(1)


def box_cropped_mask_loss(prototypes: torch.Tensor, coefficients: torch.Tensor, targets: Targets) -> torch.Tensor:
    """Yolact's mask loss: per instance, the mean binary cross-entropy of its assembled mask
    over its box (padded), then the mean over instances. All instances of an image are
    assembled at once and their boxes weight a whole-image loss (weight 1 / box area inside
    the box, 0 outside): the same sum as cropping each mask, in a few large tensor
    operations instead of hundreds of small ones, whose autograd bookkeeping cost more than
    their arithmetic on CPU."""
    if len(targets.batch) == 0:
        return prototypes.sum() * 0.0
    device = prototypes.device
    height, width = prototypes.shape[-2:]
    rows = torch.arange(height, device=device)
    cols = torch.arange(width, device=device)
    crops = targets.crops.to(device)
    inside = ((rows[None, :] >= crops[:, 0:1]) & (rows[None, :] < crops[:, 1:2]))[:, :, None] & (
        (cols[None, :] >= crops[:, 2:3]) & (cols[None, :] < crops[:, 3:4])
    )[:, None, :]  # (n, h, w)
    weight = inside.float() / inside.flatten(1).sum(dim=1).clamp_min(1)[:, None, None]
    truth = targets.masks.to(device).float()
    total = prototypes.new_zeros(())
    for image in torch.unique(targets.batch).tolist():
        chosen = (targets.batch == image).nonzero().squeeze(1).to(device)
        logits = assemble_masks(prototypes[image], coefficients[chosen])
        bce = F.binary_cross_entropy_with_logits(logits, truth[chosen], reduction="none")
        total = total + (bce * weight[chosen]).sum()
    return total / len(targets.batch)


def losses(outputs: dict[str, torch.Tensor], targets: Targets, mask_weight: float, size_weight: float) -> dict:
    """Heatmap focal loss, L1 on box size and offset, and the box-cropped mask BCE."""
    heat = focal_loss(outputs["heatmap"], targets.heatmap.to(outputs["heatmap"].device))
    n = len(targets.batch)
    if n == 0:
        zero = outputs["box"].sum() * 0
        return {"total": heat + zero, "heatmap": heat, "box": zero, "mask": zero}
    b, y, x = targets.batch, targets.cell[:, 0], targets.cell[:, 1]
    box = F.l1_loss(outputs["box"][b, :, y, x], targets.box.to(outputs["box"].device))
    coefficients = outputs["coefficients"][b, :, y, x]  # (n, k)
    mask = box_cropped_mask_loss(outputs["prototypes"], coefficients, targets)
    total = heat + size_weight * box + mask_weight * mask
    return {"total": total, "heatmap": heat, "box": box, "mask": mask}
