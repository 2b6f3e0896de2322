"""``Pipeline``: a scene's camera frames to its objects in one pass, with the shipped models.

What a packing planner needs is one call: read the views once, fuse the cloud once, segment
it (the fused method), place every instance (estimated pose, or the true one for the paper's
protocol), estimate its complete shape, and keep the objects rather than the fragments: the
segmenter's low-score instances are mostly pieces of objects it also found whole, so those
below ``PipelineConfig.min_score`` are left out (chosen on validation scenes, docs/predict.md).
``predict``, the Python API and the demo all call this class::

    from clutter_shape import Pipeline

    pipeline = Pipeline()                      # loads the shipped models once
    prediction = pipeline.predict("data_test/test/000000")
    for obj in prediction.objects:
        print(obj.category, obj.score, obj.T_world_obj[:3, 3], obj.extent)
    prediction.save("pred/000000")             # the spec's files (section 2)
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.predictions import Segmentation, ViewMaskSet, save_view_masks
from clutter_shape.dataset.reader import SceneData, load_scene
from clutter_shape.dataset.shape_predictions import EstimatedObject, save_estimates
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud

PoseMode = Literal["estimated", "known"]
Method = Literal["ours", "direct"]


@dataclass(frozen=True)
class PipelineConfig:
    """What ``Pipeline`` runs, and which instances it keeps."""

    method: Method = "ours"
    """``ours``: each instance's pose, then the category template deformed and fitted to its
    points; ``direct``: the FS-Net-style baseline of Table III, pose and size regressed in one
    step and the template stretched to that size (``pose.direct``; estimated poses only)."""
    pose: PoseMode = "estimated"
    """``estimated``: from each instance's points and category alone (``pose.EstimatedPose``);
    ``known``: the true pose from scene_objects.json (the paper's protocol; simulated scenes only)."""
    min_score: float = 0.4
    """Instances the segmenter scores below this are dropped before pose and shape. Chosen for
    Table III's F1 with estimated poses on both validation sets (``benchmarks/predict_threshold.py``,
    docs/predict.md): 79.2 -> 82.4 on `data/val` (0.3: 81.8, 0.5: 81.5) and 55.8 -> 60.3 on the
    held-out instances of `data_unseen/val` (0.3: 59.0, 0.5: 60.1)."""
    single_view_min_score: float = 0.2
    """The same for a scene seen by one camera (a one-view capture): the fused method's scores
    were learnt on five views, and one view's instances score lower. Chosen on single-view
    captures of the validation scenes (``benchmarks/capture_threshold.py``, docs/predict.md)."""
    device: str = "cpu"
    segmentation_model: Path | None = None
    """Fused segmentation model (default: the shipped one)."""
    point_model: Path | None = None
    """The point model the fused model was trained with (default: the shipped one)."""
    shape_model: Path | None = None
    pose_model: Path | None = None
    direct_model: Path | None = None
    """The baseline's model, with ``method="direct"`` (default: the shipped one)."""


@dataclass(eq=False)
class Prediction:
    """One scene's objects, with the segmentation that indexes them and what it cost."""

    scene: str
    objects: list[EstimatedObject]
    """In the world frame: category, score, ``T_world_obj``, ``extent``, deformation,
    ``shape_points`` (complete surface) and ``mesh`` (the deformed template)."""
    segmentation: Segmentation
    """The fused cloud's points and their instance (index into ``objects``, -1 none)."""
    skipped: list[dict]
    """Instances left out: below ``min_score``, too few points, no pose."""
    view_masks: ViewMaskSet
    method: dict
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall time per stage: ``fuse``, ``segment``, ``shape`` (pose and shape), ``write``."""

    def save(self, pred_dir: str | Path) -> Path:
        """Write the spec's files (objects.json last, so a killed write never looks finished)
        and the per-view masks; returns the objects.json path."""
        start = time.perf_counter()
        pred_dir = Path(pred_dir)
        save_view_masks(pred_dir, self.view_masks)
        path = save_estimates(pred_dir, self.scene, self.method, self.objects, self.skipped, self.segmentation)
        self.seconds["write"] = time.perf_counter() - start
        return path


def model_record(path: Path) -> dict[str, str]:
    """{"path", "sha256"} of a model file, for the method record of a prediction."""
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


class Pipeline:
    """The shipped (or given) fused segmentation, pose and shape models, loaded once."""

    def __init__(self, config: PipelineConfig | None = None):
        from clutter_shape.pose.estimate import EstimatedPose
        from clutter_shape.pose.model_io import SHIPPED_POSE_MODEL
        from clutter_shape.segmentation.fused.predict import FusedSegmenter
        from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL
        from clutter_shape.segmentation.rgb.model_io import SHIPPED_FUSED_MODEL
        from clutter_shape.shape.estimate import ShapeEstimator
        from clutter_shape.shape.model_io import SHIPPED_SHAPE_MODEL

        self.config = config = config or PipelineConfig()
        if config.pose not in ("estimated", "known"):
            raise ClutterShapeError(f"pose must be 'estimated' or 'known', not {config.pose!r}")
        if config.method not in ("ours", "direct"):
            raise ClutterShapeError(f"method must be 'ours' or 'direct', not {config.method!r}")
        if config.method == "direct" and config.pose == "known":
            raise ClutterShapeError("the direct baseline regresses its own poses: it has no known-pose mode")
        for name in ("min_score", "single_view_min_score"):
            if not 0.0 <= getattr(config, name) <= 1.0:  # nan too
                raise ClutterShapeError(f"{name} must lie in 0..1, not {getattr(config, name)}")
        self.segmenter = FusedSegmenter(config.segmentation_model, config.device, point_model=config.point_model)
        self.shape = ShapeEstimator(config.shape_model, device=config.device)
        self.estimated = self.direct = None
        if config.method == "direct":
            from clutter_shape.pose.direct import SHIPPED_DIRECT_MODEL, DirectEstimator

            self.direct = DirectEstimator(config.direct_model, self.shape.bank, config.device)
        elif config.pose == "estimated":
            bank, scale_range = self.shape.fit_bank, self.shape.model.config.scale_range
            self.estimated = EstimatedPose(config.pose_model, None, config.device, bank, scale_range)
        models = {
            "segmentation_model": Path(config.segmentation_model or SHIPPED_FUSED_MODEL),
            "point_model": Path(config.point_model or SHIPPED_POINT_MODEL),
            "shape_model": Path(config.shape_model or SHIPPED_SHAPE_MODEL),
        }
        if self.estimated is not None:
            models["pose_model"] = Path(config.pose_model or SHIPPED_POSE_MODEL)
        if self.direct is not None:
            models["direct_model"] = Path(config.direct_model or SHIPPED_DIRECT_MODEL)
        self.method: dict = {
            "pipeline": "predict",
            "method": config.method,
            "segmentation": "fused",
            "pose": config.pose,
            "min_score": config.min_score,
            "single_view_min_score": config.single_view_min_score,
            "deform": self.shape.mode,
            "estimate": asdict(self.shape.config),
            **{name: model_record(path) for name, path in models.items()},
        }
        if self.estimated is not None:
            self.method["pose_fit"] = asdict(self.estimated.config)

    def predict(self, scene: SceneData | str | Path) -> Prediction:
        """The objects of one scene (a scene folder or a loaded ``SceneData``)."""
        from clutter_shape.pose.views import depth_views
        from clutter_shape.segmentation.rgb.detect import mask_set
        from clutter_shape.shape.estimate import renumbered, segments_of, skip_record
        from clutter_shape.shape.pose import KnownPose

        seconds: dict[str, float] = {}
        start = time.perf_counter()
        if not isinstance(scene, SceneData):
            scene = load_scene(scene)
        known = self.config.pose == "known"
        if known and scene.objects is None:
            raise ClutterShapeError(f"{scene.path}: pose 'known' needs scene_objects.json (true poses)")
        cloud: FusedCloud = fuse_scene(scene, with_labels=known)  # the labels only to look the true poses up
        seconds["fuse"] = time.perf_counter() - start

        start = time.perf_counter()
        masks = self.segmenter.view_masks(scene, cloud)
        segmentation = self.segmenter.segment(scene, cloud.points, masks)
        seconds["segment"] = time.perf_counter() - start

        start = time.perf_counter()
        segments = segments_of(segmentation)
        single = len(scene.views) == 1
        threshold = self.config.single_view_min_score if single else self.config.min_score
        name = "single_view_min_score" if single else "min_score"
        kept = [s for s in segments if s.score >= threshold]
        skipped = [
            skip_record(s, f"score {s.score:.3f} below {name} {threshold:g}") for s in segments if s.score < threshold
        ]
        if self.direct is not None:
            objects, order, left = self.direct.estimate(kept)
        else:
            source = KnownPose(scene, cloud) if known else self.estimated.observing(depth_views(scene.views))
            result = self.shape.estimate(kept, source)  # type: ignore[arg-type]
            objects, order, left = result.objects, result.kept, result.skipped
        seconds["shape"] = time.perf_counter() - start
        return Prediction(
            scene=scene.name,
            objects=objects,
            segmentation=renumbered(segmentation, order),
            skipped=sorted(skipped + left, key=lambda s: s["segment"]),
            view_masks=mask_set(masks),
            method=self.method,
            seconds=seconds,
        )
