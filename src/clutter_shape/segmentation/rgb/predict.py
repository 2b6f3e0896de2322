"""Segmenting a scene with the RGB branch: 2D instances per view, projected and merged."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from clutter_shape.dataset.cloud import CloudSample
from clutter_shape.dataset.predictions import Segmentation
from clutter_shape.dataset.reader import SceneData
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud
from clutter_shape.segmentation.rgb.config import MergeConfig
from clutter_shape.segmentation.rgb.data import network_input, view_image
from clutter_shape.segmentation.rgb.detect import ViewMasks, detect
from clutter_shape.segmentation.rgb.merge import merge_partitions, partitions, segmentation_from_partitions
from clutter_shape.segmentation.rgb.model_io import load_rgb_model
from clutter_shape.segmentation.rgb.naming import name_masks


class RGBSegmenter:
    """``segment --method rgb`` with a model file (default: the shipped model)."""

    method = "rgb"
    """Whose shipped model loads when no model file is given."""

    def __init__(
        self, model: Path | None = None, device: str = "cpu", merge: MergeConfig | None = None, naming: bool = True
    ):
        self.model = load_rgb_model(model, device, self.method)
        if self.method == "rgb" and self.model.config.fusion is not None:
            raise ClutterShapeError(f"{model} is a fused model, not an RGB one (segment it with --method fused)")
        self.device = device
        self.merge = merge or self.model.config.merge
        self.naming = naming and self.model.classifier is not None
        """Whether the mask classifier names the masks (the model has one, and ``naming``);
        otherwise the detector's heatmap does, as in the paper."""

    def context(self, scene: SceneData, cloud: FusedCloud | CloudSample | None) -> torch.Tensor | None:
        """The network's context input for the views of ``scene``: none for the RGB branch
        (``fused.predict.FusedSegmenter`` carries the point features into the views)."""
        return None

    def view_masks(self, scene: SceneData, cloud: FusedCloud | CloudSample | None = None) -> list[ViewMasks]:
        """Instances of every view, masks at the views' full resolution. ``cloud``, the
        scene's fused cloud (anything with its ``points`` and ``colors``), spares the fused
        method fusing it again."""
        config = self.model.config
        images = [view_image(view, config.network) for view in scene.views]
        inputs = network_input(images, config.network).to(self.device)
        context = self.context(scene, cloud)
        with torch.no_grad():
            outputs = self.model.network(inputs, None if context is None else context.to(self.device))
        found = [
            detect(outputs, k, config.detect, (view.camera.height, view.camera.width))
            for k, view in enumerate(scene.views)
        ]
        if self.naming:
            found = name_masks(self.model.classifier, inputs, images, found, config.naming.crop)
        return found

    def segment(self, scene: SceneData, points: np.ndarray, masks: list[ViewMasks] | None = None) -> Segmentation:
        """Instances of the fused cloud ``points`` (n, 3) of ``scene``; ``masks`` reuses view masks."""
        masks = masks if masks is not None else self.view_masks(scene)
        parts = partitions(points, scene.views, masks, self.merge)
        merged = merge_partitions(
            points, parts, self.merge.chamfer_threshold, self.merge.across_categories, self.merge.chamfer_samples
        )
        return segmentation_from_partitions(points, merged, len(scene.views), self.merge)

    def with_merge(self, **changes: object) -> RGBSegmenter:
        """The same segmenter with other merging settings (for tuning h and the erosion)."""
        other = copy.copy(self)
        other.merge = replace(self.merge, **changes)
        return other
