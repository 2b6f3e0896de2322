"""From network outputs to instance masks of a view: centre peaks, Yolact mask assembly
cropped to the predicted box, Fast NMS, and disjoint masks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from clutter_shape.dataset.predictions import ViewMaskSet
from clutter_shape.segmentation.rgb.config import DetectConfig
from clutter_shape.segmentation.rgb.network import assemble_masks
from clutter_shape.segmentation.rgb.targets import HEAD_STRIDE, PROTO_STRIDE


@dataclass(frozen=True, eq=False)
class ViewMasks:
    """The instances found in one view, as a label image: masks are disjoint."""

    labels: np.ndarray
    """(H, W) int64 index of the mask holding each pixel, -1 for none, at the size asked for."""
    category: np.ndarray
    """(m,) int64."""
    score: np.ndarray
    """(m,) float64 in 0..1, best first."""
    heat: np.ndarray | None = None
    """(m, C) float64 every category's centre heat at each mask's peak cell (its 3x3 maximum,
    so a rival category peaking a cell away counts; the named category's entry is the score),
    for the mask classifier to weigh against (``naming.name_masks``)."""
    category_scores: np.ndarray | None = None
    """(m, C) float64 category probabilities of each mask once the mask classifier has named
    it (``naming.name_masks``), which the merging's votes use; None when the detector named it."""

    def mask(self, index: int) -> np.ndarray:
        """(H, W) bool mask ``index``."""
        return self.labels == index


def mask_set(found: list[ViewMasks]) -> ViewMaskSet:
    """The masks of all views as the file ``view_masks.npz`` stores them."""
    labels, view, offset = [], [], 0
    for k, masks in enumerate(found):
        image = masks.labels
        labels.append(np.where(image >= 0, image + offset, -1))
        view += [k] * len(masks.score)
        offset += len(masks.score)
    return ViewMaskSet(
        labels=np.stack(labels),
        view=np.array(view, dtype=np.int64),
        category=np.concatenate([m.category for m in found]),
        score=np.concatenate([m.score for m in found]),
    )


def detect(outputs: dict[str, torch.Tensor], index: int, config: DetectConfig, size: tuple[int, int]) -> ViewMasks:
    """Instances of image ``index`` of a batch's outputs, masks at ``size`` = (height, width)."""
    heat = torch.sigmoid(outputs["heatmap"][index])  # (C, h8, w8)
    pooled = F.max_pool2d(heat[None], 3, 1, 1)[0]
    peaks = heat * (pooled == heat)
    scores, flat = peaks.reshape(-1).topk(min(config.max_detections, peaks.numel()))
    keep = scores > config.score_threshold
    scores, flat = scores[keep], flat[keep]
    _, h8, w8 = heat.shape
    category, cell = flat // (h8 * w8), flat % (h8 * w8)
    y, x = cell // w8, cell % w8
    box = outputs["box"][index][:, y, x]  # (4, n)
    width, height = box[0].exp() * HEAD_STRIDE, box[1].exp() * HEAD_STRIDE
    cx, cy = (x + box[2]) * HEAD_STRIDE, (y + box[3]) * HEAD_STRIDE
    prototypes = outputs["prototypes"][index]
    logits = assemble_masks(prototypes, outputs["coefficients"][index][:, y, x].T)  # (n, h2, w2)
    h2, w2 = logits.shape[-2:]
    rows = (torch.arange(h2, device=logits.device) + 0.5) * PROTO_STRIDE
    cols = (torch.arange(w2, device=logits.device) + 0.5) * PROTO_STRIDE
    margin = 1.15  # Yolact crops to the box; a little slack keeps borders the box regression cut
    inside_y = (rows[None] - cy[:, None]).abs() <= 0.5 * margin * height[:, None] + PROTO_STRIDE
    inside_x = (cols[None] - cx[:, None]).abs() <= 0.5 * margin * width[:, None] + PROTO_STRIDE
    probability = torch.sigmoid(logits) * (inside_y[:, :, None] & inside_x[:, None, :])
    masks = probability > config.mask_threshold
    area = masks.flatten(1).sum(1)
    valid = area * PROTO_STRIDE**2 >= config.min_pixels
    masks, probability, scores, category = masks[valid], probability[valid], scores[valid], category[valid]
    rivals = pooled[:, y[valid], x[valid]].T  # (n, C)
    keep = fast_nms(masks, category, scores, config.nms_iou)
    probability, scores, category = probability[keep], scores[keep], category[keep]
    rivals = rivals[keep].scatter(1, category[:, None], scores[:, None])
    labels = np.full(size, -1, dtype=np.int64)
    if len(keep):
        # Disjoint masks: each pixel goes to the best-scored mask that claims it. Fast NMS
        # returns its detections best first, so that is the first claiming one.
        owner = torch.full(size, -1, dtype=torch.long, device=probability.device)
        for m, (window, claimed) in reversed(list(enumerate(claimed_windows(probability, size, config)))):
            owner[window] = torch.where(claimed, m, owner[window])  # worst first: better masks overwrite
        labels = owner.cpu().numpy()
    return ViewMasks(
        labels,
        category.cpu().numpy().astype(np.int64),
        scores.cpu().numpy().astype(np.float64),
        rivals.cpu().numpy().astype(np.float64),
    )


def claimed_windows(
    probability: torch.Tensor, size: tuple[int, int], config: DetectConfig
) -> list[tuple[tuple[slice, slice], torch.Tensor]]:
    """Each mask's pixels at ``size`` (bilinear upsampling of ``probability`` (n, h2, w2), over
    ``mask_threshold``), as a window of the image and the claims inside it.

    A mask is zero outside its box crop, and a bilinear pixel is zero where its 2x2 source
    pixels are, so when ``size`` is a whole multiple of the prototypes' each mask is upsampled
    in its own window (its nonzero rows and columns, two zero ones around): the same values
    as upsampling the whole image (the window starts on a source pixel, so every output pixel
    maps to the same source position and weights), in a fraction of the time."""
    n, h2, w2 = probability.shape
    factor = size[0] // h2
    if (h2 * factor, w2 * factor) != tuple(size):
        full = F.interpolate(probability[None], size=size, mode="bilinear", align_corners=False)[0]
        whole = (slice(None), slice(None))
        return [(whole, claims) for claims in full > config.mask_threshold]
    out = []
    rows, cols = probability.amax(dim=2) > 0, probability.amax(dim=1) > 0  # (n, h2), (n, w2)
    for m in range(n):
        r, c = torch.nonzero(rows[m]).flatten(), torch.nonzero(cols[m]).flatten()
        if len(r) == 0 or len(c) == 0:
            out.append(((slice(0, 0), slice(0, 0)), torch.zeros((0, 0), dtype=torch.bool)))
            continue
        r0, r1 = max(int(r[0]) - 2, 0), min(int(r[-1]) + 3, h2)
        c0, c1 = max(int(c[0]) - 2, 0), min(int(c[-1]) + 3, w2)
        crop = probability[m, r0:r1, c0:c1][None, None]
        values = F.interpolate(
            crop, size=((r1 - r0) * factor, (c1 - c0) * factor), mode="bilinear", align_corners=False
        )
        window = (slice(r0 * factor, r1 * factor), slice(c0 * factor, c1 * factor))
        out.append((window, values[0, 0] > config.mask_threshold))
    return out


def fast_nms(masks: torch.Tensor, category: torch.Tensor, scores: torch.Tensor, threshold: float) -> torch.Tensor:
    """Yolact's Fast NMS on masks: drop a detection whose mask IoU with a better-scored one of
    its category exceeds ``threshold``. Returns kept indices, best first."""
    if len(scores) == 0:
        return torch.zeros(0, dtype=torch.long, device=scores.device)
    order = scores.argsort(descending=True)
    flat = masks[order].flatten(1).float()
    inter = flat @ flat.T
    area = flat.sum(1)
    iou = inter / (area[:, None] + area[None] - inter).clamp_min(1)
    same = category[order][:, None] == category[order][None]
    iou = torch.triu(iou * same, diagonal=1)
    return order[iou.max(dim=0).values <= threshold]
