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
from clutter_shape.dataset.cloud import load_sample
from clutter_shape.dataset.reader import load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.mask_ap import view_instances
from clutter_shape.evaluation.segmentation_ap import SceneInstances, SegmentationAPConfig, segmentation_ap
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import ImageTrainConfig, RGBSegConfig
from clutter_shape.segmentation.rgb.data import ViewImage, context_input, load_view_images, network_input
from clutter_shape.segmentation.rgb.detect import detect
from clutter_shape.segmentation.rgb.merge import merge_partitions_at, partitions, segmentation_from_partitions
from clutter_shape.segmentation.rgb.model_io import build_network, load_rgb_model, save_rgb_model
from clutter_shape.segmentation.rgb.naming import MaskClassifier, train_mask_classifier
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.predict import RGBSegmenter
from clutter_shape.segmentation.rgb.targets import build_targets, losses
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
    rgb, depth, labels, context = view.rgb, view.depth, view.labels, view.context
    if rng.random() < 0.5:
        rgb, depth, labels = rgb[:, ::-1], depth[:, ::-1], labels[:, ::-1]
        context = None if context is None else context[..., ::-1]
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
        None if context is None else np.ascontiguousarray(context),
    )


def mask_ap(
    network: ImageInstanceNet, config: RGBSegConfig, views: list[ViewImage], device: str, min_pixels: int
) -> dict:
    """2D mask AP of labelled views at the network's resolution."""
    scenes = []
    with torch.no_grad():
        for start in range(0, len(views), 8):
            chunk = views[start : start + 8]
            outputs = network(network_input(chunk, config.network).to(device), context_input(chunk, device))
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
        [(scene, sample, segmenter.view_masks(scene, sample)) for scene, sample in map(_scene_and_sample, dirs)]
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


def _scene_and_sample(scene_dir: Path) -> tuple:
    """A validation scene and its fused cloud with ground truth (the fused method's point
    features are computed from this cloud, so the scene is fused once)."""
    return load_scene(scene_dir), load_sample(scene_dir)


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
    start_from: Path | None = None,
    point_model: Path | None = None,
) -> dict:
    """Train on the views of ``dataset/train`` (2D mask AP of ``dataset/val`` after every
    epoch), tune the merging on the validation scenes (the mean over ``dataset/val`` and the
    val split of every ``tune_also`` dataset), write ``out``; checkpoints and resume as the
    training engine does them (docs/training.md). Each ``train_also`` dataset holds the same
    training scenes seen by another sensor; every training view is then drawn from one of
    the renderings at random, so the network meets both sensors' depth. The mask classifier
    trains on the training views and, with ``name_also``, on the views of the first
    ``train.max_train_scenes`` scenes of each ``name_also`` dataset's train split as well
    (more instances to name; the 2D network does not see them).

    With ``config.fusion`` it trains the fused network (``segment --method fused``): the 2D
    network's weights start from the RGB model ``start_from`` (default: the shipped one), the
    point features of every view come from ``point_model`` (default: the shipped point
    model), and the affinity's L_seg joins the losses (docs/fusion.md)."""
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
    start = _fusion_start(run, config, start_from, point_model, bool(named_also))
    views, val_views = (load_view_images(d, config.network, progress) for d in (run.train_dirs, run.val_dirs))
    others = [load_view_images(dirs, config.network, progress) for dirs in renderings]
    if config.fusion is not None and config.fusion.context == "points":
        run.say("running the point network on every scene for the point features of its views ...")
        views = _with_contexts(views, run.train_dirs, point_model, config, run)
        val_views = _with_contexts(val_views, run.val_dirs, point_model, config, run)
        others = [_with_contexts(v, d, point_model, config, run) for v, d in zip(others, renderings, strict=True)]
    hooks = _RGBHooks(
        train, config, views, val_views, others, [d for dirs in name_dirs for d in dirs], start, point_model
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
        **({"fusion_start": run.settings["fusion_start"]} if config.fusion is not None else {}),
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


def _fusion_start(
    run: Run, config: RGBSegConfig, start_from: Path | None, point_model: Path | None, name_also: bool
) -> dict | None:
    """What the fused network starts from: the RGB model ``start_from``'s network weights,
    and its mask classifier where it has one for these naming settings and no ``--name-also``
    asks for more views (the classifier learns from ground-truth masks alone, so the start
    model's is what this run would train). Puts the settings that make a checkpoint the same
    run into ``run.settings``: the fusion settings, and which RGB and point model files (by
    SHA-256) it starts from and takes point features from."""
    if config.fusion is None:
        if start_from is not None or point_model is not None:
            raise ClutterShapeError("--start-from and --point-model apply to --method fused only")
        return None
    from clutter_shape.objects.library import file_sha256
    from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL
    from clutter_shape.segmentation.rgb.model_io import SHIPPED_RGB_MODEL

    rgb = load_rgb_model(start_from)
    if rgb.config.fusion is not None or rgb.config.network != config.network:
        raise ClutterShapeError(f"--start-from {start_from}: not an RGB model with this network's settings")
    run.settings["fusion"] = asdict(config.fusion)
    run.settings["fusion_start"] = {
        "rgb_model": str(start_from or "shipped"),
        "rgb_model_sha256": file_sha256(Path(start_from or SHIPPED_RGB_MODEL)),
        "point_model": str(point_model or "shipped"),
        "point_model_sha256": file_sha256(Path(point_model or SHIPPED_POINT_MODEL)),
    }
    start = {"network": rgb.network.state_dict()}
    if rgb.classifier is not None and rgb.config.naming == config.naming and not name_also:
        start["classifier"] = {
            "network": rgb.classifier.state_dict(),
            "history": rgb.training.get("classifier_history", []),
            "copied_from": run.settings["fusion_start"]["rgb_model"],
        }
    return start


def _with_contexts(
    views: list[ViewImage], scene_dirs: list[Path], point_model: Path | None, config: RGBSegConfig, run: Run
) -> list[ViewImage]:
    """``views`` (every view of ``scene_dirs``, in order) with the point features carried into them."""
    from clutter_shape.segmentation.fused.carry import scene_contexts
    from clutter_shape.segmentation.fused.network import context_cells

    cells = context_cells(config.network)
    contexts = scene_contexts(scene_dirs, point_model, cells, run.train.device, run.progress)
    return [replace(view, context=context) for view, context in zip(views, contexts, strict=True)]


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
        start: dict | None = None,
        point_model: Path | None = None,
    ):
        self.train, self.config, self.views, self.val_views = train, config, views, val
        self.start = start
        """What a fused network starts from (``_fusion_start``)."""
        self.point_model = point_model
        self.renderings = [views, *(renderings or [])]
        """Every rendering of the training views, index-aligned (scene by scene, view by view)."""
        self.name_dirs = name_dirs or []
        """Scenes whose views the mask classifier trains on as well (read when it trains)."""
        self.classifier: MaskClassifier | None = None

    def examples(self) -> int:
        return len(self.views)

    def build(self) -> ImageInstanceNet:
        network = build_network(self.config, len(CATEGORY_NAMES))
        if self.start is not None:
            from clutter_shape.segmentation.fused.network import load_rgb_weights

            load_rgb_weights(network, self.start["network"])
        return network

    def loss(self, network: ImageInstanceNet, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        train = self.train
        pick = batch.rng.integers(len(self.renderings), size=len(batch.indices))
        chosen = [augment(self.renderings[k][i], batch.rng, train) for k, i in zip(pick, batch.indices, strict=True)]
        targets = build_targets(chosen, len(CATEGORY_NAMES), train.min_pixels)
        outputs = network(
            network_input(chosen, self.config.network).to(train.device), context_input(chosen, train.device)
        )
        loss = losses(outputs, targets, train.mask_weight, train.size_weight)
        if "affinity" in outputs:  # the fused network: the paper's L_seg on its prior map
            from clutter_shape.segmentation.fused.affinity import affinity_losses, cell_labels, ideal_affinity
            from clutter_shape.segmentation.fused.network import STRIDE

            fusion = self.config.fusion
            target = ideal_affinity(torch.from_numpy(cell_labels([v.labels for v in chosen], STRIDE)))
            terms = affinity_losses(outputs["affinity"], target.to(train.device), fusion.lam)
            loss["total"] = loss["total"] + fusion.affinity_weight * terms.total
            loss |= {"affinity": terms.total, "affinity_ce": terms.ce}
        return loss["total"], {k: float(v.detach()) for k, v in loss.items()}

    def validate(self, network: ImageInstanceNet) -> dict[str, float]:
        return mask_ap(network, self.config, self.val_views, self.train.device, self.train.min_pixels)

    def summary(self, record: dict) -> str:
        return (
            f"loss {record['total']:.3f} (heatmap {record['heatmap']:.3f}, box {record['box']:.3f}, "
            f"mask {record['mask']:.3f}"
            + (f", affinity {record['affinity']:.3f}" if "affinity" in record else "")
            + f") | val 2D mask mAP {100 * record['mask_mAP']:.1f} AP50 {100 * record['mask_AP50']:.1f}"
        )

    def train_classifier(self, result: Fit) -> dict:
        if self.start is not None and "classifier" in self.start:
            result.run.say(
                f"the mask classifier of {self.start['classifier']['copied_from']} (trained on ground truth)"
            )
            self.restore_classifier(self.start["classifier"])
            return self.start["classifier"]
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
        if self.config.fusion is None:
            segmenter = RGBSegmenter(run.out, self.train.device)
        else:
            from clutter_shape.segmentation.fused.predict import FusedSegmenter

            segmenter = FusedSegmenter(run.out, self.train.device, point_model=self.point_model)
        best, tuning = tune_merging(segmenter, run.tune_dirs, run.say)
        return {"best": best, "tuning": tuning}
