"""``segment --method fused``: the RGB branch with the fused network, the point network run
once per scene to give it the point features of every view."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from clutter_shape.dataset.cloud import CloudSample, fuse_scene
from clutter_shape.dataset.predictions import Segmentation
from clutter_shape.dataset.reader import SceneData
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud
from clutter_shape.objects.library import file_sha256
from clutter_shape.segmentation.fused.carry import point_context
from clutter_shape.segmentation.fused.naming import RefinerNaming, refine_instances
from clutter_shape.segmentation.fused.network import context_cells
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL
from clutter_shape.segmentation.predict import PointOutputs, PointSegmenter
from clutter_shape.segmentation.rgb.config import MergeConfig
from clutter_shape.segmentation.rgb.detect import ViewMasks
from clutter_shape.segmentation.rgb.predict import RGBSegmenter


def check_point_model(start: dict, point_model: Path | None, model: Path | None) -> None:
    """Refuse a point model other than the one the fused model was trained with
    (``start``: the model's ``fusion_start`` record; a model without one passes)."""
    recorded = start.get("point_model_sha256")
    path = Path(point_model) if point_model is not None else SHIPPED_POINT_MODEL
    if recorded is None or not path.is_file():  # a missing file gets the point model loader's own error
        return
    if file_sha256(path) != recorded:
        raise ClutterShapeError(
            f"the fused model {model or 'shipped'} was trained on the features of another point model than "
            f"{path} (SHA-256 {recorded[:12]}..., recorded as {start.get('point_model', '?')}): pass that one "
            "with --point-model"
        )


class FusedSegmenter(RGBSegmenter):
    """A fused model (``train segmentation --method fused``; default: the shipped one) and
    the point model whose embedding it was trained on (default: the shipped point model),
    whose refiner also names and scores the merged instances (``fused.naming``). The point
    features mean something only to the fused network that learned from them, so a point
    model file other than the one the fused model records (by SHA-256) is refused."""

    method = "fused"

    def __init__(
        self,
        model: Path | None = None,
        device: str = "cpu",
        merge: MergeConfig | None = None,
        naming: bool = True,
        point_model: Path | None = None,
        refiner: RefinerNaming | None = None,
    ):
        super().__init__(model, device, merge, naming)
        fusion = self.model.config.fusion
        if fusion is None:
            raise ClutterShapeError(f"{model} is an RGB model, not a fused one (segment it with --method rgb)")
        check_point_model(self.model.training.get("fusion_start", {}), point_model, model)
        self.points = PointSegmenter(point_model, device)
        self.carries_points = fusion.context == "points"
        """False for the ablation that learns the affinity from the 2D features alone."""
        self.refiner = refiner or RefinerNaming()
        self._outputs: tuple[SceneData, PointOutputs] | None = None
        """The point network's outputs on the last scene's cloud, kept from ``context`` for
        ``refine`` (the point model's names may blend in its per-point scores). Kept for that
        ``SceneData`` object, not its folder: a capture folder written again with new frames
        and loaded again is a new scene."""

    def point_outputs(self, scene: SceneData, cloud: FusedCloud | CloudSample | None = None) -> PointOutputs:
        """The point network's outputs on ``cloud`` (default: the scene's standard fused
        cloud), run once per scene: the last scene's are kept (for this ``scene`` object)."""
        kept = self._outputs
        if kept is not None and kept[0] is scene and (cloud is None or len(kept[1].embedding) == len(cloud.points)):
            return kept[1]
        cloud = cloud if cloud is not None else fuse_scene(scene, with_labels=False)
        self._outputs = (scene, self.points.outputs(cloud.points, cloud.colors))
        return self._outputs[1]

    def context(self, scene: SceneData, cloud: FusedCloud | CloudSample | None) -> torch.Tensor | None:
        if not self.carries_points:
            return None
        cloud = cloud if cloud is not None else fuse_scene(scene, with_labels=False)
        embedding = self.point_outputs(scene, cloud).embedding
        cells = context_cells(self.model.config.network)
        return torch.from_numpy(point_context(cloud.points, embedding, scene.views, cells)).float()

    def segment(self, scene: SceneData, points: np.ndarray, masks: list[ViewMasks] | None = None) -> Segmentation:
        """The RGB branch's instances of ``points``, then named and scored by the refiner."""
        return self.refine(scene, self.merged(scene, points, masks))

    def merged(self, scene: SceneData, points: np.ndarray, masks: list[ViewMasks] | None = None) -> Segmentation:
        """The instances as the masks' merging names and scores them (the paper's naming)."""
        return super().segment(scene, points, masks)

    def refine(self, scene: SceneData, merged: Segmentation, naming: RefinerNaming | None = None) -> Segmentation:
        """``merged`` (``merged``'s instances of ``scene``) named and scored by the point
        model's refiner (``naming``, default: the segmenter's)."""
        naming = naming or self.refiner
        probabilities = None
        if self.points.config.grouping.semantic_weight > 0.0 and naming.weight > 0.0:
            probabilities = self.point_outputs(scene).probabilities
            if len(probabilities) != len(merged.points):
                raise ValueError("the fused method segments the scene's standard fused cloud")
        return refine_instances(merged, self.points, naming, probabilities)
