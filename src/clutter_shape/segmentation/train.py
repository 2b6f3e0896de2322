"""Training the point network: semantic cross-entropy plus offset regression (SoftGroup's
point-wise losses), validation mAP after every epoch, checkpoints and resume."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from clutter_shape.dataset.reader import train_val_scenes
from clutter_shape.evaluation.segmentation_ap import SceneInstances, segmentation_ap
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.config import PointSegConfig, TrainConfig
from clutter_shape.segmentation.hierarchy import Hierarchy, build_hierarchy, concatenate
from clutter_shape.segmentation.model_io import save_model
from clutter_shape.segmentation.pointnet import PointSegNet, estimate_normals, hierarchy_tensors, input_features
from clutter_shape.segmentation.predict import instances_from_outputs
from clutter_shape.segmentation.refine import ProposalExamples, ProposalNet, train_refiner
from clutter_shape.segmentation.samples import CloudSample, load_samples
from clutter_shape.torch_io import (
    check_device,
    checkpoint_path,
    deterministic,
    one_cycle,
    resume,
    save_torch,
    training_state,
)


def _rotation_z(angle: float, flip: bool) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rotation @ np.diag([-1.0, 1.0, 1.0]) if flip else rotation


class _Prepared:
    """A sample with its hierarchy and targets, built once."""

    def __init__(self, sample: CloudSample, config: PointSegConfig):
        net = config.network
        self.sample = sample
        self.hierarchy = build_hierarchy(sample.points, net.voxel_sizes, net.neighbours)
        self.normals = estimate_normals(sample.points, self.hierarchy.neighbours[0]) if net.use_normals else None
        self.semantic = sample.semantic
        self.offsets = sample.centre_offsets


def _batch(
    items: list[_Prepared], rng: np.random.Generator | None
) -> tuple[np.ndarray, Hierarchy, np.ndarray, np.ndarray]:
    """Features, hierarchy, semantic and offset targets of several scenes, augmented when
    ``rng`` is given (rotation about z, mirror, colour jitter: all leave the hierarchy valid)."""
    features, hierarchies, semantics, offsets = [], [], [], []
    for item in items:
        rotation = np.eye(3) if rng is None else _rotation_z(rng.uniform(0, 2 * np.pi), bool(rng.integers(2)))
        colors = item.sample.colors.astype(np.float32)
        if rng is not None:
            colors = np.clip(colors * rng.uniform(0.8, 1.2, 3) + rng.normal(0, 8, 3), 0, 255)
        points = item.sample.points @ rotation.T.astype(np.float32)
        normals = None if item.normals is None else item.normals @ rotation.T.astype(np.float32)
        features.append(input_features(points, colors, normals))
        hierarchies.append(
            Hierarchy(
                points=[(p @ rotation.T).astype(np.float32) for p in item.hierarchy.points],
                neighbours=item.hierarchy.neighbours,
                parents=item.hierarchy.parents,
            )
        )
        semantics.append(item.semantic)
        offsets.append((item.offsets @ rotation.T).astype(np.float32))
    return np.concatenate(features), concatenate(hierarchies), np.concatenate(semantics), np.concatenate(offsets)


def point_losses(
    outputs: dict[str, torch.Tensor], semantic: torch.Tensor, offsets: torch.Tensor, offset_weight: float
) -> dict[str, torch.Tensor]:
    """Cross-entropy on labelled points; L1 and direction (cosine) losses on offsets."""
    labelled = semantic >= 0
    if not torch.any(labelled):
        zero = outputs["semantic"].sum() * 0.0
        return {"total": zero, "semantic": zero, "offset": zero, "direction": zero}
    ce = F.cross_entropy(outputs["semantic"][labelled], semantic[labelled])
    predicted, target = outputs["offset"][labelled], offsets[labelled]
    l1 = (predicted - target).abs().sum(dim=1).mean() / 0.1  # in units of 10 cm
    direction = -(F.normalize(predicted, dim=1, eps=1e-6) * F.normalize(target, dim=1, eps=1e-6)).sum(dim=1).mean()
    return {"total": ce + offset_weight * (l1 + direction), "semantic": ce, "offset": l1, "direction": direction}


def validation_ap(
    network: PointSegNet, refiner: ProposalNet | None, config: PointSegConfig, items: list[_Prepared], device: str
) -> dict:
    """mAP / AP25 / AP50 (0..1) of the full method on prepared validation scenes."""
    network.eval()
    scenes = []
    with torch.no_grad():
        for item in items:
            features, hierarchy, _, _ = _batch([item], None)
            out = network(torch.from_numpy(features).to(device), hierarchy_tensors(hierarchy, device))
            found = instances_from_outputs(
                item.sample.points,
                out["offset"].cpu().numpy(),
                torch.softmax(out["semantic"], 1).cpu().numpy(),
                config,
                refiner,
                device,
            )
            scenes.append(
                SceneInstances(
                    item.sample.instance, item.sample.instance_category, found.instance, found.category, found.score
                )
            )
    network.train()
    result = segmentation_ap(scenes, CATEGORY_NAMES)
    return {"mAP": result.mAP, "AP25": result.AP25, "AP50": result.AP50}


def train_point_segmentation(
    dataset: Path,
    out: Path,
    train: TrainConfig | None = None,
    config: PointSegConfig | None = None,
    progress: bool = True,
) -> dict:
    """Train on ``dataset/train``, validate on ``dataset/val``, write the model to ``out``.

    A checkpoint (``out`` + ``.checkpoint``) is written after every epoch; a rerun with the
    same settings resumes from it. The run is reproducible for a seed on one device.
    """
    with deterministic():
        return _train(dataset, out, train or TrainConfig(), config or PointSegConfig(), progress)


def _train(dataset: Path, out: Path, train: TrainConfig, config: PointSegConfig, progress: bool) -> dict:
    device = train.device
    check_device(device)
    train_dirs, val_dirs = train_val_scenes(dataset, train.max_train_scenes, train.val_scenes)

    torch.manual_seed(train.seed)
    started = time.perf_counter()
    say = (lambda text: tqdm.write(text)) if progress else (lambda text: None)
    say(f"fusing {len(train_dirs)} training and {len(val_dirs)} validation scenes ...")
    train_items = [_Prepared(s, config) for s in load_samples(train_dirs)]
    val_items = [_Prepared(s, config) for s in load_samples(val_dirs)]

    network = PointSegNet(config.network, len(CATEGORY_NAMES)).to(device)
    steps_per_epoch = int(np.ceil(len(train_items) / train.scenes_per_step))
    optimizer, scheduler = one_cycle(network, train.learning_rate, train.weight_decay, train.epochs * steps_per_epoch)
    settings = {"train": asdict(train), "config": config.to_json(), "scenes": [d.name for d in train_dirs]}
    checkpoint = checkpoint_path(out)
    state, history, first_epoch = resume(checkpoint, settings, network, optimizer, scheduler, _same_run)
    if first_epoch:
        say(f"resuming from {checkpoint} after epoch {first_epoch}")
    refiner = ProposalNet(len(CATEGORY_NAMES), config.refine.width).to(device)
    if state.get("refiner") is not None:
        refiner.load_state_dict(state["refiner"])
        refiner.eval()
    else:
        # The refiner learns from ground-truth instances only, so it trains before (and
        # independently of) the backbone, and every epoch is validated with it.
        examples = ProposalExamples([item.sample for item in train_items], config.grouping.min_points)
        say(f"training the proposal refiner on {len(examples)} instances ...")
        refiner = train_refiner(examples, len(CATEGORY_NAMES), config.refine, device, say)
        state = {**state, "refiner": refiner.state_dict()}
        if first_epoch:
            save_torch(checkpoint, {**state, "settings": settings})
    if "torch_rng" in state:
        torch.set_rng_state(state["torch_rng"])
    else:
        torch.manual_seed(train.seed)

    network.train()
    for epoch in range(first_epoch, train.epochs):
        rng = np.random.default_rng([train.seed, epoch])
        order = rng.permutation(len(train_items))
        losses = []
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{train.epochs}", unit="step", disable=not progress)
        for step in bar:
            chosen = [train_items[i] for i in order[step * train.scenes_per_step : (step + 1) * train.scenes_per_step]]
            features, hierarchy, semantic, offsets = _batch(chosen, rng)
            outputs = network(torch.from_numpy(features).to(device), hierarchy_tensors(hierarchy, device))
            loss = point_losses(
                outputs,
                torch.from_numpy(semantic).to(device),
                torch.from_numpy(offsets).to(device),
                train.offset_weight,
            )
            optimizer.zero_grad(set_to_none=True)
            loss["total"].backward()
            optimizer.step()
            scheduler.step()
            losses.append({k: float(v.detach()) for k, v in loss.items()})
            bar.set_postfix(loss=f"{losses[-1]['total']:.3f}")
        metrics = validation_ap(network, refiner, config, val_items, device)
        record = {"epoch": epoch + 1, **{k: float(np.mean([step[k] for step in losses])) for k in losses[0]}, **metrics}
        history.append(record)
        say(
            f"epoch {epoch + 1}: loss {record['total']:.3f} (semantic {record['semantic']:.3f}, offset "
            f"{record['offset']:.3f}) | val mAP {100 * metrics['mAP']:.1f} AP25 {100 * metrics['AP25']:.1f} "
            f"AP50 {100 * metrics['AP50']:.1f}"
        )
        state = training_state(settings, network, optimizer, scheduler, history, refiner=refiner.state_dict())
        save_torch(checkpoint, state)
    final = validation_ap(network, refiner, config, val_items, device)
    training = {
        "final_val": final,
        "dataset": str(dataset),
        "train_scenes": len(train_dirs),
        "val_scenes": len(val_dirs),
        "settings": asdict(train),
        "history": history,
        "seconds": time.perf_counter() - started,
    }
    save_model(out, network, config, training, refiner)
    return training


def _same_run(saved: dict, current: dict) -> bool:
    """Whether a checkpoint continues this run: same training settings, backbone and scenes
    (grouping and refinement settings do not change what the backbone learns)."""
    return (
        saved.get("train") == current["train"]
        and saved.get("config", {}).get("network") == current["config"]["network"]
        and saved.get("scenes") == current["scenes"]
    )
