"""``segment --method fused``: the RGB branch with the fused network, the point network run
once per scene to give it the point features of every view."""

from __future__ import annotations

from pathlib import Path

import torch

from clutter_shape.dataset.reader import SceneData
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud, fuse_scene
from clutter_shape.segmentation.fused.carry import point_context
from clutter_shape.segmentation.fused.network import context_cells
from clutter_shape.segmentation.predict import PointSegmenter
from clutter_shape.segmentation.rgb.config import MergeConfig
from clutter_shape.segmentation.rgb.predict import RGBSegmenter
from clutter_shape.segmentation.samples import CloudSample


class FusedSegmenter(RGBSegmenter):
    """A fused model (``train segmentation --method fused``) and the point model whose
    embedding it was trained on (default: the shipped point model)."""

    def __init__(
        self,
        model: Path,
        device: str = "cpu",
        merge: MergeConfig | None = None,
        naming: bool = True,
        point_model: Path | None = None,
    ):
        super().__init__(model, device, merge, naming)
        fusion = self.model.config.fusion
        if fusion is None:
            raise ClutterShapeError(f"{model} is an RGB model, not a fused one (segment it with --method rgb)")
        self.points = PointSegmenter(point_model, device) if fusion.context == "points" else None

    def context(self, scene: SceneData, cloud: FusedCloud | CloudSample | None) -> torch.Tensor | None:
        if self.points is None:  # the affinity from the 2D features alone
            return None
        cloud = cloud if cloud is not None else fuse_scene(scene, with_labels=False)
        embedding = self.points.outputs(cloud.points, cloud.colors).embedding
        cells = context_cells(self.model.config.network)
        return torch.from_numpy(point_context(cloud.points, embedding, scene.views, cells)).float()
