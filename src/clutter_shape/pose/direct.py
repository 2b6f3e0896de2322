"""The FS-Net-style baseline of Table III: pose and size regressed directly, no template
deformation (Chen et al., FS-Net, CVPR 2021, in the decoupled form the issue names).

One global feature of the instance's observed points (the same EdgeConv backbone as the
canonical-coordinate network) feeds per-category heads for two axis vectors (z, the
symmetry axis; x, the "red" axis FS-Net adds for asymmetric objects), a translation
residual from the points' mean and a size residual from the category's mean extent (log
ratio). The loss forgives a category's symmetric turns: for the axial groups only z counts
(either sign for ``axial_flip``), for the box group the best of its four turns. The object's
shape is the category template stretched to the regressed box, so Tables I and III compare
a pose-and-size regressor with the deformed, fitted templates of ours.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from clutter_shape.dataset.shape_predictions import EstimatedObject
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORIES, category_id
from clutter_shape.objects.symmetry import group_of_kind
from clutter_shape.pose.config import PoseNetConfig
from clutter_shape.pose.model_io import load_pose_network, save_pose_network
from clutter_shape.pose.network import COORD_SCALE, EdgeConv, _PointDense, edge_features
from clutter_shape.shape.estimate import skip_record
from clutter_shape.shape.pose import Segment
from clutter_shape.shape.regressor import TemplateBank
from clutter_shape.shape.samples import fixed_count

FORMAT = "clutter-shape-direct-pose/1"
SHIPPED_DIRECT_MODEL = Path(__file__).parent / "data" / "direct_pose_model.pt"
"""The baseline ``predict --method direct`` uses by default (made by ``train direct-pose``)."""


OUTPUTS = 12
"""Per category: z vector (3), x vector (3), translation residual (3, in COORD_SCALE), log size ratio (3)."""


class DirectPoseNet(nn.Module):
    """``forward(points (B, N, 3) world m, category (B,))`` -> (B, 12) raw outputs and the
    points' mean (B, 3)."""

    def __init__(self, config: PoseNetConfig, num_categories: int):
        super().__init__()
        self.config, self.num_categories = config, num_categories
        widths = (3, *config.channels)
        self.blocks = nn.ModuleList(EdgeConv(widths[i], widths[i + 1]) for i in range(len(config.channels)))
        self.global_layer = _PointDense(sum(config.channels), config.global_width)
        self.category = nn.Embedding(num_categories, config.category_width)
        self.head = nn.Sequential(  # no batch norm on one vector per instance: a last batch may hold one
            nn.Linear(config.global_width + config.category_width, config.head_width),
            nn.ReLU(inplace=True),
            nn.Linear(config.head_width, config.head_width // 2),
            nn.ReLU(inplace=True),
            nn.Linear(config.head_width // 2, OUTPUTS * num_categories),
        )

    def forward(self, points: torch.Tensor, category: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        local, centre = edge_features(self.blocks, self.config.neighbours, points)
        pooled = self.global_layer(local).amax(dim=1)
        out = self.head(torch.cat([pooled, self.category(category)], dim=-1))
        out = out.reshape(len(points), self.num_categories, OUTPUTS)
        return out[torch.arange(len(points), device=points.device), category], centre


def rotation_from_axes(z: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) rotations whose third and first columns are ``z`` and ``x`` (B, 3) made
    orthonormal (Gram-Schmidt: z kept, x the part of x across z)."""
    z = nn.functional.normalize(z, dim=-1)
    x = nn.functional.normalize(x - (x * z).sum(-1, keepdim=True) * z, dim=-1)
    return torch.stack([x, torch.cross(z, x, dim=-1), z], dim=-1)


def direct_loss(
    out: torch.Tensor,
    centre: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    log_size: torch.Tensor,
    category: torch.Tensor,
) -> torch.Tensor:
    """(B,) loss of raw outputs against true rotations (B, 3, 3), translations (B, 3) m and
    log size ratios (B, 3): 1 - cos of the axes under the category's symmetry, L1 of the
    translation (dm) and of the log size ratio."""
    z, x = nn.functional.normalize(out[:, 0:3], dim=-1), nn.functional.normalize(out[:, 3:6], dim=-1)
    rows = []
    for b, c in enumerate(category.tolist()):
        symmetry = CATEGORIES[c].symmetry
        if symmetry == "sphere":  # every rotation is right
            rows.append(z[b].sum() * 0)
            continue
        if symmetry in ("axial", "axial_flip"):
            cosine = z[b] @ rotation[b, :, 2]
            rows.append(1 - (cosine.abs() if symmetry == "axial_flip" else cosine))
            continue
        group = torch.from_numpy(group_of_kind(symmetry).elements).to(rotation)
        turned = rotation[b] @ group  # (G, 3, 3): every equally right rotation
        costs = (1 - turned[:, :, 2] @ z[b]) + (1 - turned[:, :, 0] @ x[b])
        rows.append(costs.min())
    axes = torch.stack(rows)
    shift = (out[:, 6:9] - (translation - centre) / COORD_SCALE).abs().sum(dim=-1)
    size = (out[:, 9:12] - log_size).abs().sum(dim=-1)
    return axes + shift + size


@dataclass(frozen=True, eq=False)
class DirectModel:
    network: DirectPoseNet
    config: PoseNetConfig
    mean_extent: dict[str, list[float]]
    """Each category's mean true extent (m) on the training instances: the size prior."""
    training: dict = field(default_factory=dict)


def save_direct_model(path: Path, model: DirectModel) -> None:
    save_pose_network(path, FORMAT, model.network, model.config, model.training, mean_extent=model.mean_extent)


def load_direct_model(path: Path | None = None, device: str = "cpu") -> DirectModel:
    """A baseline model file (default: the shipped one), in eval mode on ``device``."""
    path = Path(path) if path is not None else SHIPPED_DIRECT_MODEL
    network, config, payload = load_pose_network(path, FORMAT, "direct pose model", DirectPoseNet, device)
    try:
        mean_extent = {str(k): [float(v) for v in e] for k, e in payload["mean_extent"].items()}
    except (KeyError, AttributeError, TypeError, ValueError):
        raise ClutterShapeError(f"{path}: a direct pose model needs its categories' mean extents") from None
    return DirectModel(network, config, mean_extent, payload.get("training", {}))  # type: ignore[arg-type]


def direct_poses(
    model: DirectModel, clouds: list[np.ndarray], categories: list[str], seed: int = 0, device: str = "cpu"
) -> tuple[np.ndarray, np.ndarray]:
    """(B, 4, 4) T_world_obj and (B, 3) extents (m) of observed clouds ((n, 3) world m each)."""
    rng = np.random.default_rng(seed)
    points = np.stack([fixed_count(c, model.config.input_points, rng) for c in clouds]).astype(np.float32)
    ids = torch.tensor([category_id(c) for c in categories], device=device)
    with torch.no_grad():
        out, centre = model.network(torch.from_numpy(points).to(device), ids)
        rotation = rotation_from_axes(out[:, 0:3], out[:, 3:6])
        translation = centre + out[:, 6:9] * COORD_SCALE
    poses = np.tile(np.eye(4), (len(clouds), 1, 1))
    poses[:, :3, :3], poses[:, :3, 3] = rotation.double().cpu().numpy(), translation.double().cpu().numpy()
    prior = np.array([model.mean_extent[c] for c in categories])
    return poses, prior * np.exp(out[:, 9:12].double().cpu().numpy())


class DirectEstimator:
    """Objects from segments by the direct regressor: pose and size, and the category's
    template stretched to that size as its shape (no deformation fitted)."""

    def __init__(self, model: Path | None, bank: TemplateBank, device: str = "cpu", min_points: int = 20):
        self.model, self.bank, self.device, self.min_points = load_direct_model(model, device), bank, device, min_points

    def estimate(self, segments: list[Segment]) -> tuple[list[EstimatedObject], list[int], list[dict]]:
        """The objects (numbered 0..k-1), the segment index of each, and the skipped segments."""
        usable = [s for s in segments if len(s.points) >= self.min_points]
        reason = f"fewer than {self.min_points} points"
        skipped = [skip_record(s, reason) for s in segments if len(s.points) < self.min_points]
        if not usable:
            return [], [], skipped
        clouds, categories = [s.points for s in usable], [s.category for s in usable]
        poses, extents = direct_poses(self.model, clouds, categories, 0, self.device)
        objects = []
        for k, (segment, pose, extent) in enumerate(zip(usable, poses, extents, strict=True)):
            key = segment.category
            vertices = self.bank.vertices[key].double().numpy()
            scale = extent / np.maximum(np.ptp(vertices, axis=0), 1e-9)
            stretched = vertices * scale
            stretched -= 0.5 * (stretched.min(axis=0) + stretched.max(axis=0))
            samples = self.bank.samplers[key](torch.from_numpy(stretched).float()[None])[0].numpy()
            faces = self.bank.faces[key].numpy()
            objects.append(EstimatedObject.placed(k, segment, pose, stretched, faces, samples, scale, 0.0, key))
        return objects, [s.index for s in usable], skipped
