"""Shape estimation of every segmented instance: observed points to the canonical frame,
the regressor's box-cage parameters, the deformed template fitted to the observed points
(``shape.surface_fit``) and placed in the world."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sparse
import torch

from clutter_shape.dataset.predictions import Segmentation, renumbered_labels
from clutter_shape.dataset.shape_predictions import EstimatedObject
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud
from clutter_shape.geometry.transforms import invert_transform, transform_points
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id
from clutter_shape.shape.config import DEFORM_MODES, DeformMode, EstimateConfig
from clutter_shape.shape.deform import deform
from clutter_shape.shape.model_io import load_shape_model
from clutter_shape.shape.pose import FirstEstimate, PoseSource, Segment
from clutter_shape.shape.refine import refine_parameters, template_fit
from clutter_shape.shape.samples import fixed_count
from clutter_shape.shape.surface_fit import fit_surface, mesh_laplacian


@dataclass
class SceneEstimate:
    objects: list[EstimatedObject]
    skipped: list[dict] = field(default_factory=list)
    """{"segment", "category", "num_points", "reason"} of each segment left out."""
    kept: list[int] = field(default_factory=list)
    """Segment index of each object, in order."""


def segments_of(segmentation: Segmentation) -> list[Segment]:
    """The instances of a segmentation, each with its points."""
    order = np.argsort(segmentation.instance, kind="stable")
    bounds = np.searchsorted(segmentation.instance[order], np.arange(len(segmentation.instance_category) + 1))
    segments = []
    for m, category in enumerate(segmentation.instance_category):
        if not 0 <= category < len(CATEGORY_NAMES):
            raise ClutterShapeError(f"segmentation instance {m} has unknown category id {category}")
        points = segmentation.points[order[bounds[m] : bounds[m + 1]]]
        segments.append(Segment(m, CATEGORY_NAMES[int(category)], float(segmentation.instance_score[m]), points))
    return segments


def segmentation_from_truth(cloud: FusedCloud, categories: dict[int, str]) -> Segmentation:
    """Ground-truth segmentation of a fused cloud: one instance per labelled inst_id (score 1)."""
    ids = np.array(sorted(int(i) for i in np.unique(cloud.labels) if i >= 0), dtype=np.int64)
    instance = renumbered_labels(cloud.labels, ids)
    missing = [int(i) for i in ids if int(i) not in categories]
    if missing:
        raise ClutterShapeError(f"the masks show instances {missing} that scene_objects.json does not list")
    instance_category = np.array([category_id(categories[int(i)]) for i in ids], dtype=np.int64)
    category = np.where(instance >= 0, instance_category[np.maximum(instance, 0)] if len(ids) else -1, -1)
    return Segmentation(cloud.points, instance, category, instance_category, np.ones(len(ids)))


class ShapeEstimator:
    """Estimates shapes with a trained regressor (default: the shipped model)."""

    def __init__(
        self,
        model: Path | None = None,
        deform_mode: DeformMode = "full",
        config: EstimateConfig | None = None,
        device: str = "cpu",
    ):
        if deform_mode not in DEFORM_MODES:
            raise ClutterShapeError(f"--deform must be one of {', '.join(DEFORM_MODES)}, got {deform_mode!r}")
        self.model = load_shape_model(model, device)
        self.config = config or EstimateConfig()
        self.mode = deform_mode
        self.device = device
        self.bank = self.model.bank(self.config.shape_points, self.config.seed)
        self.fit_bank = self.model.bank(self.config.refine.samples, self.config.refine.seed)
        self._laplacians: dict[str, sparse.csr_matrix] = {}

    def _laplacian(self, key: str) -> sparse.csr_matrix:
        """The surface fit's mesh Laplacian of a template, built on first use."""
        if key not in self._laplacians:
            self._laplacians[key] = mesh_laplacian(self.bank.faces[key].numpy(), len(self.bank.vertices[key]))
        return self._laplacians[key]

    def _candidates(self, category: str) -> list[str]:
        """The template keys tried for a category: all of them, or the main one alone."""
        return self.bank.keys_of(category) if self.config.choice.variants else [category]

    def parameters(
        self, segments: list[Segment], canonical: list[np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
        """(k, 3) alpha, (k,) eps, the template key and (k, 3) the half turn (diagonal) of each
        segment, from its points in its canonical frame (``canonical``).

        A category with several templates has each one regressed and fitted, and so has each
        half turn of a template that its group forgives and that changes how it looks (which
        side a sprayer's head or a banana's stem is on, ``TemplateBank.turns``); the row that
        fits the observed points best is kept (``refine.template_fit``). The turn is the
        template's pose in the segment's frame, which the caller folds into the pose."""
        unturned = np.ones((len(segments), 3))
        if self.mode == "none" or not segments:
            return unturned, np.zeros(len(segments)), [s.category for s in segments], unturned
        points = self.model.config.input_points
        observed = np.stack(
            [fixed_count(c, points, np.random.default_rng(self.config.seed)) for c in canonical]
        ).astype(np.float32)
        # One row per (segment, template of its category, distinct half turn of that template).
        rows = [
            (i, key, turn)
            for i, s in enumerate(segments)
            for key in self._candidates(s.category)
            for turn in self.bank.turns(key)
        ]
        owner = torch.tensor([i for i, _, _ in rows])
        keys = [key for _, key, _ in rows]
        signs = torch.from_numpy(np.stack([turn for _, _, turn in rows]).astype(np.float32))
        observed_t = (torch.from_numpy(observed)[owner] * signs[:, None, :]).to(self.device)
        template = torch.stack([self.bank.network_points[key] for key in keys]).to(self.device)
        category = torch.tensor([category_id(segments[i].category) for i, _, _ in rows], device=self.device)
        with torch.no_grad():
            outputs = self.model.network(observed_t, template, category)
        scale, surface = outputs[self.mode]
        scale, surface = refine_parameters(
            self.fit_bank,
            keys,
            observed_t,
            scale,
            surface,
            self.mode,
            self.config.refine,
            self.model.config.scale_range,
            self.model.config.surface_range,
        )
        fit = torch.zeros(len(rows), device=self.device)
        rows_of = np.bincount(owner.numpy(), minlength=len(segments))
        for key in dict.fromkeys(keys):
            group = torch.tensor([r for r, k in enumerate(keys) if k == key], device=self.device)
            if rows_of[owner[group[0]]] > 1:
                score = template_fit(
                    self.fit_bank, key, observed_t[group], scale[group], surface[group], self.config.choice
                )
                fit = fit.index_put((group,), score)
        best: dict[int, int] = {}
        for r, (i, _, _) in enumerate(rows):
            if i not in best or float(fit[r]) < float(fit[best[i]]):
                best[i] = r
        chosen = torch.tensor([best[i] for i in range(len(segments))], device=self.device)
        return (
            scale[chosen].double().cpu().numpy(),
            surface[chosen].double().cpu().numpy(),
            [keys[best[i]] for i in range(len(segments))],
            np.stack([rows[best[i]][2] for i in range(len(segments))]),
        )

    def estimate(self, segments: list[Segment], pose_source: PoseSource) -> SceneEstimate:
        """Objects for the usable segments (renumbered 0..k-1), the others listed as skipped.
        The pose source may fit its poses again with the regressed scale (``refit``)."""
        result = SceneEstimate(objects=[])
        for segment in segments:
            if segment.category not in self.bank:
                raise ClutterShapeError(f"the shape model has no template for category {segment.category!r}")
        large = [s for s in segments if len(s.points) >= self.config.min_points]
        found = dict(zip([s.index for s in large], pose_source.poses(large), strict=True))
        usable, poses = [], []
        for segment in segments:
            reason = None
            if len(segment.points) < self.config.min_points:
                reason = f"fewer than {self.config.min_points} points"
            elif found[segment.index] is None:
                reason = f"no {pose_source.name} pose"
            if reason is not None:
                result.skipped.append(skip_record(segment, reason))
                continue
            usable.append(segment)
            poses.append(found[segment.index])
        canonical = canonical_points(usable, poses)
        scale, surface, keys, turns = self.parameters(usable, canonical)
        poses = [pose @ np.diag([*turn, 1.0]) for pose, turn in zip(poses, turns, strict=True)]
        if usable:  # an estimated pose is fitted again with the scale (a known one stays)
            scale_free = self.mode in ("full", "scale")
            poses, scale = pose_source.refit(FirstEstimate(usable, poses, scale, surface, keys, scale_free))
            canonical = canonical_points(usable, poses)
        for k, (segment, pose, key) in enumerate(zip(usable, poses, keys, strict=True)):
            a = torch.from_numpy(scale[k : k + 1]).float()
            e = torch.from_numpy(surface[k : k + 1]).float()
            vertices = deform(self.bank.vertices[key], a, e)
            if self.config.surface_fit.enabled:
                fitted = fit_surface(
                    vertices[0].numpy(),
                    self.bank.faces[key].numpy(),
                    canonical[k],
                    self.config.surface_fit,
                    self._laplacian(key),
                )
                vertices = torch.from_numpy(fitted.astype(np.float32))[None]
            samples = self.bank.samplers[key](vertices)[0].numpy()
            faces = self.bank.faces[key].numpy()
            result.objects.append(
                EstimatedObject.placed(k, segment, pose, vertices[0].numpy(), faces, samples, scale[k], surface[k], key)
            )
            result.kept.append(segment.index)
        return result


def skip_record(segment: Segment, reason: str) -> dict:
    """The ``skipped`` entry of objects.json for a segment left out, and why."""
    return {"segment": segment.index, "category": segment.category, "num_points": len(segment.points), "reason": reason}


def canonical_points(segments: list[Segment], poses: list[np.ndarray]) -> list[np.ndarray]:
    """Each segment's observed points in the canonical frame of its pose."""
    return [transform_points(invert_transform(T), s.points) for s, T in zip(segments, poses, strict=True)]


def renumbered(segmentation: Segmentation, kept: list[int]) -> Segmentation:
    """The segmentation restricted to the kept instances, numbered as the objects."""
    instance = renumbered_labels(segmentation.instance, kept)
    kept_array = np.asarray(kept, dtype=np.int64)
    return Segmentation(
        points=segmentation.points,
        instance=instance,
        category=np.where(instance >= 0, segmentation.category, -1),
        instance_category=segmentation.instance_category[kept_array],
        instance_score=segmentation.instance_score[kept_array],
    )
