"""Running a trained point network on a cloud: probabilities, offsets, embeddings, instances."""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from clutter_shape.dataset.predictions import Segmentation
from clutter_shape.geometry.pointcloud import FusedCloud
from clutter_shape.segmentation.config import PointSegConfig
from clutter_shape.segmentation.grouping import InstanceSet, proposals, resolve_overlaps
from clutter_shape.segmentation.hierarchy import build_hierarchy
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL, load_model
from clutter_shape.segmentation.pointnet import estimate_normals, hierarchy_tensors, input_features
from clutter_shape.segmentation.refine import ProposalNet, score_proposals


@dataclass(frozen=True, eq=False)
class PointOutputs:
    """Per-point outputs of the network."""

    probabilities: np.ndarray
    """(n, num_categories) float32 softmax category scores."""
    offsets: np.ndarray
    """(n, 3) float32 predicted vector to the instance centre, metres."""
    embedding: np.ndarray
    """(n, embedding) float32 features: what the affinity fusion of the RGB branch consumes."""


def blend_categories(refined: np.ndarray, semantic: np.ndarray, weight: float) -> np.ndarray:
    """Per-proposal category probabilities (m, c): the refiner's ``refined`` and the mean of
    the backbone's per-point scores ``semantic`` blended geometrically, ``weight`` on the
    backbone's (0: the refiner alone). The two disagree in useful ways: the refiner sees the
    proposal's whole shape but no colour, the backbone sees colour and the neighbourhood."""
    if weight <= 0.0:
        return refined
    log = (1.0 - weight) * np.log(refined + 1e-6) + weight * np.log(semantic + 1e-6)
    blended = np.exp(log - log.max(axis=1, keepdims=True))
    return blended / blended.sum(axis=1, keepdims=True)


def instances_from_outputs(
    points: np.ndarray,
    offsets: np.ndarray,
    probabilities: np.ndarray,
    config: PointSegConfig,
    refiner: ProposalNet | None,
    device: str = "cpu",
) -> InstanceSet:
    """Soft grouping, then (with a refiner) each proposal renamed and scored by
    p(category) x predicted IoU, then overlaps resolved by score."""
    found = proposals(points, offsets, probabilities, config.grouping)
    return instances_from_proposals(points, probabilities, found, config, refiner, device)


def instances_from_proposals(
    points: np.ndarray,
    probabilities: np.ndarray,
    found: list[tuple[float, int, np.ndarray]],
    config: PointSegConfig,
    refiner: ProposalNet | None,
    device: str = "cpu",
    scored: tuple[np.ndarray, np.ndarray] | None = None,
) -> InstanceSet:
    """``instances_from_outputs`` after the grouping: the grouping's proposals ``found``
    (``grouping.proposals``) renamed and rescored by the refiner, overlaps resolved. The
    tuning groups once per setting and calls this for each setting that shares a grouping,
    with the refiner's answers for ``found`` (``scored``: ``score_proposals``' output)
    when it has them already."""
    if refiner is not None and found:
        members = [m for _, _, m in found]
        if scored is None:
            scored = score_proposals(
                refiner, points, members, config.refine.points, device, config.grouping.refiner_views
            )
        elif not len(scored[0]) == len(scored[1]) == len(found):
            raise ValueError(f"{len(found)} proposals but the refiner's answers for {len(scored[1])}")
        refined, iou = scored
        semantic = np.stack([probabilities[m].mean(axis=0) for m in members])
        blended = blend_categories(refined, semantic, config.grouping.semantic_weight)
        best = blended.argmax(axis=1)
        found = [(float(blended[k, c] * iou[k]), int(c), m) for k, (c, m) in enumerate(zip(best, members, strict=True))]
    return resolve_overlaps(found, len(points), config.grouping)


class PointSegmenter:
    """The point method: ``outputs`` for per-point predictions, ``segment`` for instances."""

    def __init__(self, model_path: str | Path | None = None, device: str = "cpu"):
        self.device = device
        self.model_path = Path(model_path) if model_path is not None else SHIPPED_POINT_MODEL
        model = load_model(self.model_path, device)
        self.network, self.refiner = model.network, model.refiner
        self.config, self.training = model.config, model.training

    @torch.no_grad()
    def outputs(self, points: np.ndarray, colors: np.ndarray) -> PointOutputs:
        cfg = self.config.network
        n = len(points)
        num_categories = self.network.semantic_head.out_features
        if n == 0:
            return PointOutputs(
                np.zeros((0, num_categories), np.float32),
                np.zeros((0, 3), np.float32),
                np.zeros((0, cfg.embedding), np.float32),
            )
        hierarchy = build_hierarchy(points, cfg.voxel_sizes, cfg.neighbours)
        normals = estimate_normals(hierarchy.points[0], hierarchy.neighbours[0]) if cfg.use_normals else None
        features = torch.from_numpy(input_features(points, colors, normals)).to(self.device)
        result = self.network(features, hierarchy_tensors(hierarchy, self.device))
        return PointOutputs(
            probabilities=torch.softmax(result["semantic"], dim=1).cpu().numpy(),
            offsets=result["offset"].cpu().numpy(),
            embedding=result["embedding"].cpu().numpy(),
        )

    def with_grouping(self, **changes: object) -> PointSegmenter:
        """The same segmenter (networks shared) with other grouping settings."""
        other = copy.copy(self)
        other.config = replace(self.config, grouping=replace(self.config.grouping, **changes))
        return other

    def instances(self, points: np.ndarray, outputs: PointOutputs) -> InstanceSet:
        return instances_from_outputs(
            points, outputs.offsets, outputs.probabilities, self.config, self.refiner, self.device
        )

    def segment(self, cloud: FusedCloud) -> Segmentation:
        """The spec's segmentation of a fused cloud."""
        outputs = self.outputs(cloud.points, cloud.colors)
        found = self.instances(cloud.points, outputs)
        # A point's category is its instance's (as refined), -1 outside every instance.
        category = np.where(found.instance >= 0, found.category[np.maximum(found.instance, 0)], -1).astype(np.int32)
        return Segmentation(
            points=cloud.points,
            instance=found.instance,
            category=category,
            instance_category=found.category,
            instance_score=found.score,
        )
