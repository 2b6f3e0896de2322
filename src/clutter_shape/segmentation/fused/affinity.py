"""The pixel affinity of the paper's fusion, its ideal target and its losses.

The paper (its affinity equations, after Context Prior, Yu et al. CVPR 2020) predicts for
each view k an affinity A^k (N x N over the N pixels of the feature map, a_ij in (0, 1): how
likely pixels i and j show the same object) and supervises it with the ideal affinity C^k
(c_ij = 1 where the ground truth puts i and j on one object):

    L_ce  = -1/(K N^2) sum_k sum_ij [c_ij log a_ij + (1 - c_ij) log(1 - a_ij)]
    L_p   = 1/K sum_k log( sum_ij c_ij a_ij / sum_ij a_ij )                  (precision)
    L_r   = 1/K sum_k log( sum_ij c_ij a_ij / sum_ij c_ij )                  (recall)
    L_s   = 1/K sum_k log( sum_ij (1 - c_ij)(1 - a_ij) / sum_ij (1 - c_ij) )  (specificity)
    L_seg = L_ce - lambda (L_p + L_r + L_s)

The paper sums L_p, L_r and L_s over the whole matrix of a view; Context Prior computes the
same ratios row by row (one per pixel) and averages them. We follow the paper: the sums are
taken over each view's whole matrix, then averaged over the views. A view whose
pixels all show one object has no pair with c_ij = 0, so its specificity is undefined; it
is left out of L_s (and the mean is over the views that have one), as every view has at
least one pair with c_ij = 1 (a pixel with itself).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

BACKGROUND = -1
"""Label of pixels that show no object (the table, the floor, no depth): they form one group
of their own in the ideal affinity, since they are one surface to tell apart from objects."""


def ideal_affinity(labels: torch.Tensor) -> torch.Tensor:
    """(K, N) integer instance labels of the feature-map pixels of K views (``BACKGROUND``
    where no object) -> (K, N, N) float, 1 where two pixels carry the same label."""
    if labels.dim() != 2:
        raise ValueError(f"labels must be (views, pixels), got shape {tuple(labels.shape)}")
    return (labels[:, :, None] == labels[:, None, :]).to(torch.float32)


def cell_labels(labels: list[np.ndarray], stride: int) -> np.ndarray:
    """(K, N) int64 instance label of each feature cell of K label images (h, w): the label of
    the cell's centre pixel, ``stride`` pixels a cell."""
    centre = stride // 2
    return np.stack([np.asarray(lab)[centre::stride, centre::stride].reshape(-1) for lab in labels]).astype(np.int64)


@dataclass(frozen=True)
class AffinityLosses:
    """The paper's affinity terms for a batch of views (scalars), and L_seg."""

    ce: torch.Tensor
    precision: torch.Tensor
    recall: torch.Tensor
    specificity: torch.Tensor
    total: torch.Tensor
    """L_seg = L_ce - lambda (L_p + L_r + L_s)."""


def affinity_losses(logits: torch.Tensor, target: torch.Tensor, weight: float, eps: float = 1e-6) -> AffinityLosses:
    """The paper's L_ce, L_p, L_r, L_s and L_seg (``weight`` is its lambda) of predicted
    affinity ``logits`` (K, N, N; a = sigmoid(logits)) against the ideal affinity ``target``
    (K, N, N, entries 0 or 1).

    The cross-entropy is computed from the logits (stable where a is close to 0 or 1); the
    log ratios add ``eps`` to numerator and denominator, so a view whose predicted affinity
    is all but zero gives a large finite loss rather than log(0)."""
    if logits.shape != target.shape or logits.dim() != 3 or logits.shape[1] != logits.shape[2]:
        raise ValueError(
            f"logits and target must both be (views, N, N), got {tuple(logits.shape)} and {tuple(target.shape)}"
        )
    affinity = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target)  # the mean over K N^2 pairs
    same = (target * affinity).sum(dim=(1, 2))
    precision = torch.log((same + eps) / (affinity.sum(dim=(1, 2)) + eps)).mean()
    recall = torch.log((same + eps) / (target.sum(dim=(1, 2)) + eps)).mean()
    different = (1 - target).sum(dim=(1, 2))
    has_negatives = different > 0
    if bool(has_negatives.any()):
        rejected = ((1 - target) * (1 - affinity)).sum(dim=(1, 2))
        specificity = torch.log((rejected[has_negatives] + eps) / (different[has_negatives] + eps)).mean()
    else:
        specificity = logits.new_zeros(())
    total = ce - weight * (precision + recall + specificity)
    return AffinityLosses(ce, precision, recall, specificity, total)
