"""Training the 2D network on the views of simulated scenes, validating 2D mask AP after every
epoch, then tuning the mask erosion and the merging threshold h on the validation scenes'
fused clouds."""

from __future__ import annotations

import itertools
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from clutter_shape.dataset.reader import load_scene, train_val_scenes
from clutter_shape.evaluation.mask_ap import view_instances
from clutter_shape.evaluation.segmentation_ap import SceneInstances, SegmentationAPConfig, segmentation_ap
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import ImageTrainConfig, RGBSegConfig
from clutter_shape.segmentation.rgb.data import ViewImage, load_view_images, network_input
from clutter_shape.segmentation.rgb.detect import detect
from clutter_shape.segmentation.rgb.merge import merge_partitions, partitions, segmentation_from_partitions
from clutter_shape.segmentation.rgb.model_io import save_rgb_model
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.predict import RGBSegmenter
from clutter_shape.segmentation.rgb.targets import build_targets, losses
from clutter_shape.segmentation.samples import load_sample
from clutter_shape.torch_io import (
    check_device,
    checkpoint_path,
    deterministic,
    one_cycle,
    resume,
    save_torch,
    training_state,
)

THRESHOLDS = (1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3, 3.2e-3, 6.4e-3, 1.28e-2, 2.56e-2)
"""Candidate merging thresholds h (chamfer distance, m^2) tried on the validation scenes."""
EROSIONS = (1, 2, 3, 4)
"""Candidate mask erosions (pixels at 640x480) tried with every h."""


_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


def hue_rotation(angle: float) -> np.ndarray:
    """(3, 3) matrix that rotates hues by ``angle`` (radians) about the grey axis, keeping
    brightness (rotation of the chroma plane of YIQ)."""
    c, s = np.cos(angle), np.sin(angle)
    rotate = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return np.linalg.inv(_RGB_TO_YIQ) @ rotate @ _RGB_TO_YIQ


def augment(view: ViewImage, rng: np.random.Generator, train: ImageTrainConfig) -> ViewImage:
    """Horizontal flip, colour jitter, and for shares of the views a random hue rotation or
    grey (labels follow the flip)."""
    rgb, depth, labels = view.rgb, view.depth, view.labels
    if rng.random() < 0.5:
        rgb, depth, labels = rgb[:, ::-1], depth[:, ::-1], labels[:, ::-1]
    colour = rgb.astype(np.float32)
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
    network.eval()
    scenes = []
    with torch.no_grad():
        for start in range(0, len(views), 8):
            chunk = views[start : start + 8]
            outputs = network(network_input(chunk, config.network).to(device))
            for i, view in enumerate(chunk):
                found = detect(outputs, i, config.detect, view.labels.shape)
                scenes.append(view_instances(found.labels, found.category, found.score, view.labels, view.categories))
    network.train()
    result = segmentation_ap(scenes, CATEGORY_NAMES, SegmentationAPConfig(min_gt_points=min_pixels))
    return {"mask_mAP": result.mAP, "mask_AP50": result.AP50}


def tune_merging(segmenter: RGBSegmenter, val_dirs: list[Path], say) -> tuple[dict, dict]:
    """The mask erosion (EROSIONS), category rule (the paper's one category, or any) and h
    (THRESHOLDS) with the best point mAP, then AP50, on the validation scenes. Returns (the
    chosen merge settings, the mAP and AP50 of every combination)."""
    prepared = []
    for scene_dir in val_dirs:
        sample = load_sample(scene_dir)
        scene = load_scene(scene_dir)
        prepared.append((scene, sample, segmenter.view_masks(scene)))
    results, scores = {}, {}
    for erosion in EROSIONS:
        merge = replace(segmenter.merge, erosion=erosion)
        parts = [partitions(sample.points, scene.views, masks, merge) for scene, sample, masks in prepared]
        for across, threshold in itertools.product((False, True), THRESHOLDS):
            scenes = []
            for (scene, sample, _), scene_parts in zip(prepared, parts, strict=True):
                merged = merge_partitions(sample.points, scene_parts, threshold, across, merge.chamfer_samples)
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
            result = segmentation_ap(scenes, CATEGORY_NAMES)
            rule = "any category" if across else "one category"
            key = f"erosion {erosion}, {rule}, h {threshold:g}"
            results[key] = {
                "erosion": erosion,
                "across_categories": across,
                "h": threshold,
                "mAP": result.mAP,
                "AP50": result.AP50,
            }
            scores[(erosion, across, threshold)] = (result.mAP, result.AP50)
            say(f"{key} m^2: val mAP {100 * result.mAP:.1f}, AP50 {100 * result.AP50:.1f}")
    erosion, across, threshold = max(scores, key=lambda chosen: scores[chosen])
    return {"erosion": erosion, "across_categories": across, "chamfer_threshold": threshold}, results


def train_rgb_segmentation(
    dataset: Path,
    out: Path,
    train: ImageTrainConfig | None = None,
    config: RGBSegConfig | None = None,
    progress: bool = True,
) -> dict:
    """Train on the views of ``dataset/train``, validate on ``dataset/val``, write ``out``.

    A checkpoint (``out`` + ``.checkpoint``) is written after every epoch; a rerun with the
    same settings resumes from it. The run is reproducible for a seed on one device.
    """
    with deterministic():
        return _train(dataset, out, train or ImageTrainConfig(), config or RGBSegConfig(), progress)


def _train(dataset: Path, out: Path, train: ImageTrainConfig, config: RGBSegConfig, progress: bool) -> dict:
    device = train.device
    check_device(device)
    train_dirs, val_dirs = train_val_scenes(dataset, train.max_train_scenes, train.val_scenes)
    started = time.perf_counter()
    say = (lambda text: tqdm.write(text)) if progress else (lambda text: None)
    say(f"reading the views of {len(train_dirs)} training and {len(val_dirs)} validation scenes ...")
    train_views = load_view_images(train_dirs, config.network, progress)
    val_views = load_view_images(val_dirs, config.network, progress)

    torch.manual_seed(train.seed)
    network = ImageInstanceNet(config.network, len(CATEGORY_NAMES)).to(device)
    steps_per_epoch = int(np.ceil(len(train_views) / train.batch_size))
    optimizer, scheduler = one_cycle(network, train.learning_rate, train.weight_decay, train.epochs * steps_per_epoch)
    # Only what shapes the weights: merging and decoding settings may change without retraining.
    settings = {"train": asdict(train), "network": asdict(config.network), "scenes": [d.name for d in train_dirs]}
    checkpoint = checkpoint_path(out)
    state, history, first_epoch = resume(checkpoint, settings, network, optimizer, scheduler)
    earlier = float(state.get("seconds", 0.0))  # time spent by the runs this one resumes
    if first_epoch:
        say(f"resuming from {checkpoint} after epoch {first_epoch}")

    network.train()
    for epoch in range(first_epoch, train.epochs):
        rng = np.random.default_rng([train.seed, epoch])
        order = rng.permutation(len(train_views))
        records = []
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{train.epochs}", unit="step", disable=not progress)
        for step in bar:
            chosen = [
                augment(train_views[i], rng, train)
                for i in order[step * train.batch_size : (step + 1) * train.batch_size]
            ]
            targets = build_targets(chosen, len(CATEGORY_NAMES), train.min_pixels)
            outputs = network(network_input(chosen, config.network).to(device))
            loss = losses(outputs, targets, train.mask_weight, train.size_weight)
            optimizer.zero_grad(set_to_none=True)
            loss["total"].backward()
            optimizer.step()
            scheduler.step()
            records.append({k: float(v.detach()) for k, v in loss.items()})
            bar.set_postfix(loss=f"{records[-1]['total']:.3f}")
        metrics = mask_ap(network, config, val_views, device, train.min_pixels)
        record = {"epoch": epoch + 1, **{k: float(np.mean([r[k] for r in records])) for k in records[0]}, **metrics}
        history.append(record)
        say(
            f"epoch {epoch + 1}: loss {record['total']:.3f} (heatmap {record['heatmap']:.3f}, box {record['box']:.3f}, "
            f"mask {record['mask']:.3f}) | val 2D mask mAP {100 * metrics['mask_mAP']:.1f} "
            f"AP50 {100 * metrics['mask_AP50']:.1f}"
        )
        seconds = earlier + time.perf_counter() - started
        save_torch(checkpoint, training_state(settings, network, optimizer, scheduler, history, seconds=seconds))

    network.eval()
    save_rgb_model(out, network, config, {"history": history})  # so the segmenter can load it for tuning
    say("tuning the mask erosion, the category rule and h of the merging on the validation scenes ...")
    best, tuning = tune_merging(RGBSegmenter(out, device), val_dirs, say)
    config = replace(config, merge=replace(config.merge, **best))
    rule = "any category" if best["across_categories"] else "one category"
    chosen = f"erosion {best['erosion']}, {rule}, h {best['chamfer_threshold']:g}"
    training = {
        "dataset": str(dataset),
        "train_scenes": len(train_dirs),
        "train_views": len(train_views),
        "val_scenes": len(val_dirs),
        "settings": asdict(train),
        "history": history,
        "merge_tuning": tuning,
        **best,
        "final_val": {**(history[-1] if history else {}), **tuning[chosen]},
        "seconds": earlier + time.perf_counter() - started,
        "resumed_after_epoch": first_epoch,  # 0: all in this run
    }
    save_rgb_model(out, network, config, training)
    return training
