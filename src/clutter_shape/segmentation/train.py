"""Training the point network: semantic cross-entropy plus offset regression (SoftGroup's
point-wise losses), validation mAP after every epoch. Two stages of the training engine
(checkpoints and resume): the proposal refiner once, then the backbone in epochs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from clutter_shape.evaluation.segmentation_ap import SceneInstances, segmentation_ap
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.config import PointSegConfig, TrainConfig
from clutter_shape.segmentation.hierarchy import Hierarchy, build_hierarchy, concatenate
from clutter_shape.segmentation.model_io import save_model
from clutter_shape.segmentation.pointnet import PointSegNet, estimate_normals, hierarchy_tensors, input_features
from clutter_shape.segmentation.predict import instances_from_outputs
from clutter_shape.segmentation.refine import ProposalExamples, ProposalNet, train_refiner
from clutter_shape.segmentation.samples import CloudSample, load_samples
from clutter_shape.training import Batch, Epochs, Fit, Once, Run, fit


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
    result = segmentation_ap(scenes, CATEGORY_NAMES)
    return {"mAP": result.mAP, "AP25": result.AP25, "AP50": result.AP50}


def train_point_segmentation(
    dataset: Path,
    out: Path,
    train: TrainConfig | None = None,
    config: PointSegConfig | None = None,
    progress: bool = True,
) -> dict:
    """Train the refiner, then the backbone on ``dataset/train`` (mAP on ``dataset/val``
    after every epoch), and write the model to ``out``; checkpoints and resume as the
    training engine does them (docs/training.md)."""
    train, config = train or TrainConfig(), config or PointSegConfig()
    run = Run.open(dataset, out, train, progress)
    run.settings["config"] = config.to_json()
    run.same_run = _same_run
    run.say(f"fusing {len(run.train_dirs)} training and {len(run.val_dirs)} validation scenes ...")
    train_items, val_items = ([_Prepared(s, config) for s in load_samples(d)] for d in (run.train_dirs, run.val_dirs))
    hooks = _PointHooks(train, config, train_items, val_items)
    result = fit(
        run,
        [
            Once("refiner", hooks.train_refiner, hooks.restore_refiner),
            Epochs("backbone", hooks, train.epochs, train.scenes_per_step, train.learning_rate, train.weight_decay),
        ],
    )
    trained = result.trained["backbone"]
    training = result.record("backbone", final_val=trained.metrics)
    save_model(out, trained.network, config, training, hooks.refiner)
    return training


class _PointHooks:
    """The point network's hooks for the training engine. The refiner learns from ground-truth
    instances only, so it trains before (and independently of) the backbone, and every epoch
    is validated with it."""

    def __init__(self, train: TrainConfig, config: PointSegConfig, items: list[_Prepared], val_items: list[_Prepared]):
        self.train, self.config, self.items, self.val_items = train, config, items, val_items
        self.refiner: ProposalNet | None = None

    def train_refiner(self, result: Fit) -> dict:
        examples = ProposalExamples([item.sample for item in self.items], self.config.grouping.min_points)
        result.run.say(f"training the proposal refiner on {len(examples)} instances ...")
        self.refiner = train_refiner(
            examples, len(CATEGORY_NAMES), self.config.refine, self.train.device, result.run.say
        )
        return {"network": self.refiner.state_dict()}

    def restore_refiner(self, state: dict) -> None:
        self.refiner = ProposalNet(len(CATEGORY_NAMES), self.config.refine.width).to(self.train.device)
        self.refiner.load_state_dict(state["network"])
        self.refiner.eval()

    def examples(self) -> int:
        return len(self.items)

    def build(self) -> PointSegNet:
        return PointSegNet(self.config.network, len(CATEGORY_NAMES))

    def loss(self, network: PointSegNet, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        device = self.train.device
        features, hierarchy, semantic, offsets = _batch([self.items[i] for i in batch.indices], batch.rng)
        outputs = network(torch.from_numpy(features).to(device), hierarchy_tensors(hierarchy, device))
        loss = point_losses(
            outputs,
            torch.from_numpy(semantic).to(device),
            torch.from_numpy(offsets).to(device),
            self.train.offset_weight,
        )
        return loss["total"], {k: float(v.detach()) for k, v in loss.items()}

    def validate(self, network: PointSegNet) -> dict[str, float]:
        return validation_ap(network, self.refiner, self.config, self.val_items, self.train.device)

    def summary(self, record: dict) -> str:
        return (
            f"loss {record['total']:.3f} (semantic {record['semantic']:.3f}, offset {record['offset']:.3f}) | "
            f"val mAP {100 * record['mAP']:.1f} AP25 {100 * record['AP25']:.1f} AP50 {100 * record['AP50']:.1f}"
        )


def _same_run(saved: dict, current: dict) -> bool:
    """Whether a checkpoint continues this run: same training settings, backbone and scenes
    (grouping and refinement settings do not change what the backbone learns)."""
    return (
        saved.get("train") == current["train"]
        and saved.get("config", {}).get("network") == current["config"]["network"]
        and saved.get("scenes") == current["scenes"]
    )
