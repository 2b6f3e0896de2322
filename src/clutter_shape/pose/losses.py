"""The canonical-coordinate loss under each instance's symmetry group.

The coordinates of a can's points are only defined up to a turn about its axis (and a flip):
a network that cannot tell the turn must not be punished for the one it picks. The target
is therefore the symmetric copy nearest to the prediction, found without gradients: for the
discrete groups (a box's 4, 8 or 24 turns, a banana's flip) by trying each element; for
every rotation about z in closed form (the 2D Procrustes angle of the xy coordinates), so no
sampling of angles leaves a residual; for the flip by trying both sides; for ``sphere`` (every
rotation) by the 3D Procrustes rotation. Then a Huber loss in centimetres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.nn import functional

from clutter_shape.objects.symmetry import TURN_X, SymmetryGroup

CM = 100.0
MAX_ELEMENTS = 24
"""The largest discrete group (a cube's): smaller ones are padded with their identity."""


def _turned_about_z(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``target`` (B, N, 3) turned about z by the angle that brings it closest to ``predicted``."""
    p, t = predicted, target
    sine = (p[..., 1] * t[..., 0] - p[..., 0] * t[..., 1]).sum(dim=1)
    cosine = (p[..., 0] * t[..., 0] + p[..., 1] * t[..., 1]).sum(dim=1)
    angle = torch.atan2(sine, cosine)
    c, s = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
    x = c * t[..., 0] - s * t[..., 1]
    y = s * t[..., 0] + c * t[..., 1]
    return torch.stack([x, y, t[..., 2]], dim=-1)


def _rotated_procrustes(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``target`` (B, N, 3) rotated about the origin onto ``predicted`` (Kabsch, no reflection)."""
    cross = target.transpose(1, 2) @ predicted  # (B, 3, 3)
    u, _, vh = torch.linalg.svd(cross)
    sign = torch.sign(torch.det(u @ vh))
    fix = torch.diag_embed(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], dim=-1))
    rotation = u @ fix @ vh  # maps target rows onto predicted rows: t @ rotation
    return target @ rotation


def _nearest(predicted: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """Per item, the candidate of (B, G, N, 3) with the least squared error to ``predicted``."""
    error = (candidates - predicted[:, None]).square().sum(dim=-1).mean(dim=-1)  # (B, G)
    best = error.argmin(dim=1)
    return candidates[torch.arange(len(candidates), device=candidates.device), best]


def padded_elements(groups: Sequence[SymmetryGroup]) -> np.ndarray:
    """(B, 24, 3, 3) each discrete group's elements, padded with the identity."""
    out = np.broadcast_to(np.eye(3), (len(groups), MAX_ELEMENTS, 3, 3)).copy()
    for b, group in enumerate(groups):
        if not group.continuous_about_z and group.kind != "sphere":
            out[b, : len(group.elements)] = group.elements
    return out


def symmetric_targets(predicted: torch.Tensor, target: torch.Tensor, groups: Sequence[SymmetryGroup]) -> torch.Tensor:
    """(B, N, 3): each item's ``target`` moved by the element of its symmetry group that
    brings it nearest to ``predicted`` (no gradient flows through the choice)."""
    predicted, target = predicted.detach(), target.detach()
    out = target.clone()
    kinds = [g.kind for g in groups]
    discrete = [b for b, k in enumerate(kinds) if k in ("none", "box", "flip_y")]
    if discrete:
        rows = torch.tensor(discrete, dtype=torch.long, device=target.device)
        elements = torch.as_tensor(padded_elements([groups[b] for b in discrete]), dtype=target.dtype)
        candidates = torch.einsum("bnj,bgij->bgni", target[rows], elements.to(target.device))
        out[rows] = _nearest(predicted[rows], candidates)
    for kind in ("axial", "axial_flip", "sphere"):
        chosen = [b for b, k in enumerate(kinds) if k == kind]
        if not chosen:
            continue
        rows = torch.tensor(chosen, dtype=torch.long, device=target.device)
        p, t = predicted[rows], target[rows]
        if kind == "sphere":
            out[rows] = _rotated_procrustes(p, t)
            continue
        turned = _turned_about_z(p, t)
        if kind == "axial_flip":
            flip = torch.as_tensor(TURN_X, dtype=t.dtype, device=t.device)
            turned = _nearest(p, torch.stack([turned, _turned_about_z(p, t @ flip.T)], dim=1))
        out[rows] = turned
    return out


def coordinate_loss(predicted: torch.Tensor, target: torch.Tensor, groups: Sequence[SymmetryGroup]) -> torch.Tensor:
    """(B,) mean Huber loss (cm, delta 1 cm) of predicted canonical coordinates (B, N, 3, m)
    against the nearest symmetric copy of the true ones."""
    aligned = symmetric_targets(predicted, target, groups)
    loss = functional.smooth_l1_loss(predicted * CM, aligned * CM, beta=1.0, reduction="none")
    return loss.sum(dim=-1).mean(dim=-1)
