"""Training the 2D network on the views of simulated scenes, validating 2D mask AP after every
epoch, then tuning the mask erosion and the merging threshold h on the validation scenes'
fused clouds: two stages of the training engine (the network in epochs, then the tuning,
redone on every run since merging settings may change without retraining)."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from clutter_shape.dataset import layout
from clutter_shape.dataset.reader import load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.mask_ap import view_instances
from clutter_shape.evaluation.segmentation_ap import SceneInstances, SegmentationAPConfig, segmentation_ap
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import ImageTrainConfig, RGBSegConfig
from clutter_shape.segmentation.rgb.data import ViewImage, load_view_images, network_input
from clutter_shape.segmentation.rgb.detect import detect
from clutter_shape.segmentation.rgb.merge import merge_partitions_at, partitions, segmentation_from_partitions
from clutter_shape.segmentation.rgb.model_io import save_rgb_model
from clutter_shape.segmentation.rgb.naming import MaskClassifier, train_mask_classifier
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.predict import RGBSegmenter
from clutter_shape.segmentation.rgb.targets import build_targets, losses
from clutter_shape.segmentation.samples import load_sample
from clutter_shape.training import Batch, Epochs, Fit, Once, Run, fit
from clutter_shape.training.tuning import tuning_row

THRESHOLDS = (1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3, 3.2e-3, 6.4e-3, 1.28e-2, 2.56e-2)
"""Candidate merging thresholds h (chamfer distance, m^2) tried on the validation scenes."""
EROSIONS = (1, 2, 3, 4)
"""Candidate mask erosions (pixels at 640x480) tried with every h."""


_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ)


def hue_rotation(angle: float) -> np.ndarray:
    """(3, 3) matrix that rotates hues by ``angle`` (radians) about the grey axis, keeping
    brightness (rotation of the chroma plane of YIQ)."""
    c, s = np.cos(angle), np.sin(angle)
    rotate = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return _YIQ_TO_RGB @ rotate @ _RGB_TO_YIQ


def recolour_instances(
    colour: np.ndarray, labels: np.ndarray, rng: np.random.Generator, saturation: tuple[float, float] = (0.3, 1.5)
) -> np.ndarray:
    """(h, w, 3) float colours with every labelled instance given its own random look: a hue
    rotation by any angle, a saturation scale in ``saturation`` and a brightness gain in
    0.7-1.3, each drawn per instance; unlabelled pixels (-1) keep theirs. A global hue
    rotation keeps the colours of a view's objects in step, so "the yellow one is the
    mustard bottle" survives it; drawn per instance, an object's colour says nothing of its
    category, while its shading, texture and outline stay."""
    ids, index = np.unique(labels, return_inverse=True)
    index = index.reshape(labels.shape)
    count = len(ids)
    c, s = np.cos(angle := rng.uniform(-np.pi, np.pi, count)), np.sin(angle)
    chroma = rng.uniform(*saturation, count)
    gain = rng.uniform(0.7, 1.3, count)
    yiq = np.zeros((count, 3, 3))  # per instance: gain * diag(1, chroma R(angle)) in YIQ
    yiq[:, 0, 0] = 1.0
    yiq[:, 1, 1], yiq[:, 1, 2], yiq[:, 2, 1], yiq[:, 2, 2] = chroma * c, -chroma * s, chroma * s, chroma * c
    matrices = gain[:, None, None] * (_YIQ_TO_RGB @ yiq @ _RGB_TO_YIQ)
    matrices[ids < 0] = np.eye(3)
    return np.einsum("hwc,hwdc->hwd", colour, matrices.astype(np.float32)[index])


def augment(view: ViewImage, rng: np.random.Generator, train: ImageTrainConfig) -> ViewImage:
    """Horizontal flip, colour jitter, and for shares of the views a random look per instance,
    a random hue rotation or grey (labels follow the flip; the three shares are drawn apart,
    so a recoloured view may be turned or greyed too)."""
    rgb, depth, labels = view.rgb, view.depth, view.labels
    if rng.random() < 0.5:
        rgb, depth, labels = rgb[:, ::-1], depth[:, ::-1], labels[:, ::-1]
    colour = rgb.astype(np.float32)
    if train.instance_recolour > 0 and rng.random() < train.instance_recolour:
        colour = recolour_instances(colour, labels, rng)
    if rng.random() < train.hue_rotation:
        colour = colour @ hue_rotation(rng.uniform(-np.pi, np.pi)).T.astype(np.float32)
    if rng.random() < train.grayscale:
        colour = np.repeat(colour.mean(axis=2, keepdims=True), 3, axis=2)
    jitter = colour * rng.uniform(0.8, 1.2, 3) + rng.normal(0, 8, 3)
    return ViewImage(
        np.clip(jitter, 0, 255).astype(np.uint8),
        np.ascontiguousarray(depth),
        view.focal,
        np.ascontiguousarray(labels),
        view.categories,
    )


def mask_ap(
    network: ImageInstanceNet, config: RGBSegConfig, views: list[ViewImage], device: str, min_pixels: int
) -> dict:
    """2D mask AP of labelled views at the network's resolution."""
    scenes = []
    with torch.no_grad():
        for start in range(0, len(views), 8):
            chunk = views[start : start + 8]
            outputs = network(network_input(chunk, config.network).to(device))
            for i, view in enumerate(chunk):
                found = detect(outputs, i, config.detect, view.labels.shape)
                scenes.append(view_instances(found.labels, found.category, found.score, view.labels, view.categories))
    result = segmentation_ap(scenes, CATEGORY_NAMES, SegmentationAPConfig(min_gt_points=min_pixels))
    return {"mask_mAP": result.mAP, "mask_AP50": result.AP50}


def tune_merging(segmenter: RGBSegmenter, sets: list[list[Path]], say) -> tuple[dict, dict]:
    """The mask erosion (EROSIONS), category rule (the paper's one category, or any) and h
    (THRESHOLDS) with the best mean point mAP (then AP50) over the validation ``sets`` of
    scene folders. Returns (the chosen merge settings, the mAP and AP50 of every
    combination, with the mAP of each set)."""
    prepared = [
        [(scene, load_sample(d), segmenter.view_masks(scene)) for d, scene in ((d, load_scene(d)) for d in dirs)]
        for dirs in sets
    ]
    results, scores = {}, {}
    for erosion in EROSIONS:
        merge = replace(segmenter.merge, erosion=erosion)
        parts = [
            [partitions(sample.points, scene.views, masks, merge) for scene, sample, masks in group]
            for group in prepared
        ]
        for across in (False, True):
            # every h from one merging pass per scene (``merge_partitions_at``)
            merged = [
                [
                    merge_partitions_at(sample.points, scene_parts, list(THRESHOLDS), across, merge.chamfer_samples)
                    for (_, sample, _), scene_parts in zip(group, group_parts, strict=True)
                ]
                for group, group_parts in zip(prepared, parts, strict=True)
            ]
            for t, threshold in enumerate(THRESHOLDS):
                per_set = [
                    _merged_ap(group, [scene_merged[t] for scene_merged in group_merged], merge)
                    for group, group_merged in zip(prepared, merged, strict=True)
                ]
                rule = "any category" if across else "one category"
                key = f"erosion {erosion}, {rule}, h {threshold:g}"
                settings = {"erosion": erosion, "across_categories": across, "h": threshold}
                results[key], scores[(erosion, across, threshold)] = tuning_row(f"{key} m^2", settings, per_set, say)
    erosion, across, threshold = max(scores, key=lambda chosen: scores[chosen])
    return {"erosion": erosion, "across_categories": across, "chamfer_threshold": threshold}, results


def _merged_ap(group: list, group_merged: list, merge):
    """Point segmentation AP of one validation set from each scene's merged partitions."""
    scenes = []
    for (scene, sample, _), merged in zip(group, group_merged, strict=True):
        prediction = segmentation_from_partitions(sample.points, merged, len(scene.views), merge)
        scenes.append(
            SceneInstances(
                sample.instance,
                sample.instance_category,
                prediction.instance,
                prediction.instance_category,
                prediction.instance_score,
            )
        )
    return segmentation_ap(scenes, CATEGORY_NAMES)


def train_rgb_segmentation(
    dataset: Path,
    out: Path,
    train: ImageTrainConfig | None = None,
    config: RGBSegConfig | None = None,
    progress: bool = True,
    tune_also: list[Path] | tuple[Path, ...] = (),
    train_also: list[Path] | tuple[Path, ...] = (),
    name_also: list[Path] | tuple[Path, ...] = (),
) -> dict:
    """Train on the views of ``dataset/train`` (2D mask AP of ``dataset/val`` after every
    epoch), tune the merging on the validation scenes (the mean over ``dataset/val`` and the
    val split of every ``tune_also`` dataset), write ``out``; checkpoints and resume as the
    training engine does them (docs/training.md). Each ``train_also`` dataset holds the same
    training scenes seen by another sensor; every training view is then drawn from one of
    the renderings at random, so the network meets both sensors' depth. The mask classifier
    trains on the training views and, with ``name_also``, on the views of the first
    ``train.max_train_scenes`` scenes of each ``name_also`` dataset's train split as well
    (more instances to name; the 2D network does not see them)."""
    train, config = train or ImageTrainConfig(), config or RGBSegConfig()
    run = Run.open(dataset, out, train, progress, tune_also)
    # Only what shapes the weights: merging and decoding settings may change without retraining.
    run.settings["network"] = asdict(config.network)
    if not train.instance_recolour:  # absent at 0, so checkpoints written before the option still resume
        run.settings["train"].pop("instance_recolour")
    renderings = [same_scenes(Path(other), run.train_dirs) for other in train_also]
    extra = [Path(other).name for other in train_also]
    if extra:  # absent otherwise, so checkpoints written before the option still resume
        run.settings["train_also"] = extra
    run.say(
        f"reading the views of {len(run.train_dirs)} training scenes ({1 + len(renderings)} rendering(s)) and "
        f"{len(run.val_dirs)} validation scenes ..."
    )
    naming_settings = asdict(config.naming)
    name_dirs, named_also = run.more_scenes("--name-also", name_also, naming_settings, "name_also")
    hooks = _RGBHooks(
        train,
        config,
        *(load_view_images(d, config.network, progress) for d in (run.train_dirs, run.val_dirs)),
        [load_view_images(dirs, config.network, progress) for dirs in renderings],
        [d for dirs in name_dirs for d in dirs],
    )
    result = fit(
        run,
        [
            Epochs("network", hooks, train.epochs, train.batch_size, train.learning_rate, train.weight_decay),
            Once("mask classifier", hooks.train_classifier, hooks.restore_classifier, naming_settings),
            Once("merge tuning", hooks.tune),
        ],
    )
    trained, tuned = result.trained["network"], result.results["merge tuning"]
    best, tuning = tuned["best"], tuned["tuning"]
    config = replace(config, merge=replace(config.merge, **best))
    rule = "any category" if best["across_categories"] else "one category"
    chosen = f"erosion {best['erosion']}, {rule}, h {best['chamfer_threshold']:g}"
    final = {**(trained.history[-1] if trained.history else {}), **tuning[chosen]}
    training = result.record(
        "network",
        train_views=len(hooks.views),
        train_also=extra,
        merge_tuning=tuning,
        name_also=named_also,
        classifier_history=result.results["mask classifier"]["history"],
        **best,
        final_val=final,
    )
    save_rgb_model(out, trained.network, config, training, hooks.classifier)
    return training


def same_scenes(other: Path, train_dirs: list[Path]) -> list[Path]:
    """The scene folders of ``other/train`` that render ``train_dirs`` again (same names, same
    objects and poses: byte-identical ``scene_gt.json``); anything else is a one-line error."""
    dirs = [other / "train" / d.name for d in train_dirs]
    for mine, theirs in zip(train_dirs, dirs, strict=True):
        if not (theirs / layout.SCENE_GT).is_file():
            raise ClutterShapeError(
                f"--train-also: {theirs} not found: simulate the same scenes (same --scenes and --seed) into {other}"
            )
        if (theirs / layout.SCENE_GT).read_bytes() != (mine / layout.SCENE_GT).read_bytes():
            raise ClutterShapeError(
                f"--train-also: {theirs} holds another scene than {mine} (simulate it with the same --seed)"
            )
    return dirs


class _RGBHooks:
    """The 2D network's hooks for the training engine, and the merge tuning after it."""

    def __init__(
        self,
        train: ImageTrainConfig,
        config: RGBSegConfig,
        views: list[ViewImage],
        val: list[ViewImage],
        renderings: list[list[ViewImage]] | None = None,
        name_dirs: list[Path] | None = None,
    ):
        self.train, self.config, self.views, self.val_views = train, config, views, val
        self.renderings = [views, *(renderings or [])]
        """Every rendering of the training views, index-aligned (scene by scene, view by view)."""
        self.name_dirs = name_dirs or []
        """Scenes whose views the mask classifier trains on as well (read when it trains)."""
        self.classifier: MaskClassifier | None = None

    def examples(self) -> int:
        return len(self.views)

    def build(self) -> ImageInstanceNet:
        return ImageInstanceNet(self.config.network, len(CATEGORY_NAMES))

    def loss(self, network: ImageInstanceNet, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        train = self.train
        pick = batch.rng.integers(len(self.renderings), size=len(batch.indices))
        chosen = [augment(self.renderings[k][i], batch.rng, train) for k, i in zip(pick, batch.indices, strict=True)]
        targets = build_targets(chosen, len(CATEGORY_NAMES), train.min_pixels)
        outputs = network(network_input(chosen, self.config.network).to(train.device))
        loss = losses(outputs, targets, train.mask_weight, train.size_weight)
        return loss["total"], {k: float(v.detach()) for k, v in loss.items()}

    def validate(self, network: ImageInstanceNet) -> dict[str, float]:
        return mask_ap(network, self.config, self.val_views, self.train.device, self.train.min_pixels)

    def summary(self, record: dict) -> str:
        return (
            f"loss {record['total']:.3f} (heatmap {record['heatmap']:.3f}, box {record['box']:.3f}, "
            f"mask {record['mask']:.3f}) | val 2D mask mAP {100 * record['mask_mAP']:.1f} "
            f"AP50 {100 * record['mask_AP50']:.1f}"
        )

    def train_classifier(self, result: Fit) -> dict:
        views = [list(renderings) for renderings in zip(*self.renderings, strict=True)]
        if self.name_dirs:
            result.run.say(f"reading the views of {len(self.name_dirs)} more scenes for the mask classifier ...")
            views += [[view] for view in load_view_images(self.name_dirs, self.config.network, result.run.progress)]
        result.run.say(f"training the mask classifier on the ground-truth masks of {len(views)} views ...")
        self.classifier, history = train_mask_classifier(
            views,
            self.val_views,
            self.config.network,
            self.config.naming,
            lambda view, rng: augment(view, rng, self.train),
            self.train.device,
            result.run.say,
        )
        return {"network": self.classifier.state_dict(), "history": history}

    def restore_classifier(self, state: dict) -> None:
        naming = self.config.naming
        self.classifier = MaskClassifier(self.config.network.input_channels + 1, len(CATEGORY_NAMES), naming)
        self.classifier.load_state_dict(state["network"])
        self.classifier.to(self.train.device).eval()

    def tune(self, result: Fit) -> dict:
        run, trained = result.run, result.trained["network"]
        # for the segmenter
        save_rgb_model(run.out, trained.network, self.config, {"history": trained.history}, self.classifier)
        run.say("tuning the mask erosion, the category rule and h of the merging on the validation scenes ...")
        best, tuning = tune_merging(RGBSegmenter(run.out, self.train.device), run.tune_dirs, run.say)
        return {"best": best, "tuning": tuning}
