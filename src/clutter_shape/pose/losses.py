"""The canonical-coordinate loss under each category's symmetry group.

The coordinates of a can's points are only defined up to a turn about its axis (and a flip):
a network that cannot tell the turn must not be punished for the one it picks. The target
is therefore the symmetric copy nearest to the prediction, found without gradients: for the
four box turns by trying each; for every rotation about z in closed form (the 2D Procrustes
angle of the xy coordinates), so no sampling of angles leaves a residual; for the flip by
trying both sides. Then a Huber loss in centimetres.
"""

from __future__ import annotations

import torch
from torch.nn import functional

from clutter_shape.objects.categories import CATEGORIES
from clutter_shape.pose.symmetry import TURN_X, symmetry_rotations

CM = 100.0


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


def _nearest(predicted: torch.Tensor, candidates: list[torch.Tensor]) -> torch.Tensor:
    """Per item, the candidate (each (B, N, 3)) with the least squared error to ``predicted``."""
    stacked = torch.stack(candidates)  # (G, B, N, 3)
    error = (stacked - predicted).square().sum(dim=-1).mean(dim=-1)  # (G, B)
    best = error.argmin(dim=0)
    return stacked[best, torch.arange(predicted.shape[0], device=predicted.device)]


def symmetric_targets(predicted: torch.Tensor, target: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
    """(B, N, 3): each item's ``target`` moved by the element of its category's symmetry
    group that brings it nearest to ``predicted`` (no gradient flows through the choice)."""
    predicted, target = predicted.detach(), target.detach()
    out = target.clone()
    kinds = [c.symmetry for c in CATEGORIES]
    for kind in ("box", "axial", "axial_flip"):
        rows = torch.tensor([i for i, c in enumerate(category.tolist()) if kinds[c] == kind], dtype=torch.long)
        if len(rows) == 0:
            continue
        rows = rows.to(target.device)
        p, t = predicted[rows], target[rows]
        if kind == "box":
            turns = torch.as_tensor(symmetry_rotations("box"), dtype=t.dtype, device=t.device)
            chosen = _nearest(p, [t @ turn.T for turn in turns])
        else:
            chosen = _turned_about_z(p, t)
            if kind == "axial_flip":
                flip = torch.as_tensor(TURN_X, dtype=t.dtype, device=t.device)
                chosen = _nearest(p, [chosen, _turned_about_z(p, t @ flip.T)])
        out[rows] = chosen
    return out


def coordinate_loss(predicted: torch.Tensor, target: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
    """(B,) mean Huber loss (cm, delta 1 cm) of predicted canonical coordinates (B, N, 3, m)
    against the nearest symmetric copy of the true ones."""
    aligned = symmetric_targets(predicted, target, category)
    loss = functional.smooth_l1_loss(predicted * CM, aligned * CM, beta=1.0, reduction="none")
    return loss.sum(dim=-1).mean(dim=-1)
