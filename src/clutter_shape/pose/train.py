"""Training the canonical-coordinate network: each observed point's true canonical
coordinates are the instance's points mapped by the inverse true pose; the loss takes the
category's symmetry into account (``pose.losses``). After every epoch the validation
instances are posed as ``EstimatedPose`` poses them (network, then RANSAC and Umeyama) and
scored with the spec's pose error (one ``training.Epochs`` stage: checkpoints and resume)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.transforms import rotation_z, transform_points
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id
from clutter_shape.pose.config import PoseEstimateConfig, PoseNetConfig, PoseTrainConfig
from clutter_shape.pose.estimate import network_poses
from clutter_shape.pose.losses import coordinate_loss
from clutter_shape.pose.model_io import save_pose_model
from clutter_shape.pose.network import CanonicalCoordNet
from clutter_shape.shape.samples import ShapeSample, fixed_count, load_shape_samples
from clutter_shape.training import Batch, Epochs, Run, fit


def world_points(sample: ShapeSample) -> np.ndarray:
    """The sample's observed points in the world frame."""
    return transform_points(sample.T_world_obj, sample.observed)


def augment(
    sample: ShapeSample, config: PoseTrainConfig, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(world points (count, 3), their canonical coordinates) of a sample: part of the
    instance cut away beyond a random plane, a random turn about the vertical, jitter."""
    world, canonical = world_points(sample), sample.observed.astype(np.float64)
    if config.augment_drop > 0 and len(world) > 2 * count // 3:
        direction = rng.normal(size=3)
        height = (world - world.mean(axis=0)) @ direction
        keep = height <= np.quantile(height, 1.0 - rng.uniform(0.0, config.augment_drop))
        world, canonical = world[keep], canonical[keep]
    pick = fixed_count(np.arange(len(world)), count, rng)
    world, canonical = world[pick], canonical[pick]
    if config.augment_yaw:
        centre = world.mean(axis=0)
        world = (world - centre) @ rotation_z(rng.uniform(0, 2 * np.pi)).T + centre
    world = world + rng.normal(0, config.augment_jitter, world.shape)
    return world.astype(np.float32), canonical.astype(np.float32)


def pose_errors(predicted: list[np.ndarray], samples: list[ShapeSample]) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (degrees, symmetric-aware) and translation error (m) of each sample."""
    rotation = np.array(
        [
            float(s.group.rotation_error(T[:3, :3], s.T_world_obj[:3, :3]))
            for T, s in zip(predicted, samples, strict=True)
        ]
    )
    translation = np.array(
        [np.linalg.norm(T[:3, 3] - s.T_world_obj[:3, 3]) for T, s in zip(predicted, samples, strict=True)]
    )
    return rotation, translation


def pose_figures(poses: list[np.ndarray], samples: list[ShapeSample]) -> dict[str, float]:
    """The validation figures of predicted poses: shares within 10 deg 5 cm and 5 deg 2 cm (%),
    median rotation (degrees) and translation (mm) errors."""
    rotation, translation = pose_errors(poses, samples)
    return {
        "val_10deg5cm": 100 * float(np.mean((rotation <= 10) & (translation <= 0.05))),
        "val_5deg2cm": 100 * float(np.mean((rotation <= 5) & (translation <= 0.02))),
        "val_rotation_deg": float(np.median(rotation)),
        "val_translation_mm": 1000 * float(np.median(translation)),
    }


def validation_poses(
    network: CanonicalCoordNet, samples: list[ShapeSample], count: int, estimate: PoseEstimateConfig, device: str
) -> list[np.ndarray]:
    """Each sample posed as ``EstimatedPose`` would pose it."""
    poses = []
    for start in range(0, len(samples), 64):
        chunk = samples[start : start + 64]
        clouds, categories = [world_points(s) for s in chunk], [category_id(s.category) for s in chunk]
        poses.extend(network_poses(network, clouds, categories, count, estimate, device)[0])
    return poses


def train_pose(
    dataset: Path,
    out: Path,
    train: PoseTrainConfig | None = None,
    config: PoseNetConfig | None = None,
    progress: bool = True,
) -> dict:
    """Train on the instances of ``dataset/train`` (pose accuracy on ``dataset/val`` after
    every epoch) and write the model to ``out``; checkpoints and resume as the training
    engine does them (docs/training.md)."""
    train, config = train or PoseTrainConfig(), config or PoseNetConfig()
    run, train_samples, val_samples = open_run(dataset, out, train, config, progress)
    network, training = fit_stage(run, "pose", _PoseHooks(train, config, train_samples, val_samples), train)
    save_pose_model(out, network, config, training)
    return training


def open_run(
    dataset: Path, out: Path, train: PoseTrainConfig, config: PoseNetConfig, progress: bool
) -> tuple[Run, list[ShapeSample], list[ShapeSample]]:
    """The training run (resumed from its checkpoint if any) and its training and validation
    instances, those with at least ``train.min_points`` observed points."""
    run = Run.open(dataset, out, train, progress)
    run.say(f"collecting instances of {len(run.train_dirs)} training and {len(run.val_dirs)} validation scenes ...")
    train_samples = load_shape_samples(run.train_dirs, train.min_points, progress)
    val_samples = load_shape_samples(run.val_dirs, train.min_points, progress)
    if not train_samples or not val_samples:
        raise ClutterShapeError(f"{dataset}: no instance has {train.min_points} observed points in train or val")
    run.settings.update(config=config.to_json(), val_scenes=[d.name for d in run.val_dirs])
    return run, train_samples, val_samples


def fit_stage(run: Run, name: str, hooks: _PoseHooks, train: PoseTrainConfig) -> tuple[torch.nn.Module, dict]:
    """Train one ``Epochs`` stage of the hooks' network: the trained network and the record."""
    stage = Epochs(name, hooks, train.epochs, train.batch_size, train.learning_rate, train.weight_decay)
    result = fit(run, [stage])
    trained = result.trained[name]
    final = {key.removeprefix("val_"): value for key, value in trained.metrics.items()}
    return trained.network, result.record(name, final_val=final, train_instances=hooks.examples())


class _PoseHooks:
    """The pose network's hooks for the training engine."""

    def __init__(
        self,
        train: PoseTrainConfig,
        config: PoseNetConfig,
        train_samples: list[ShapeSample],
        val_samples: list[ShapeSample],
    ):
        self.train, self.config = train, config
        self.train_samples, self.val_samples = train_samples, val_samples

    def examples(self) -> int:
        return len(self.train_samples)

    def build(self) -> CanonicalCoordNet:
        return CanonicalCoordNet(self.config, len(CATEGORY_NAMES))

    def augmented(self, batch: Batch) -> tuple[list[ShapeSample], np.ndarray, np.ndarray, torch.Tensor]:
        """A batch's samples, their augmented world points and canonical coordinates (B, n, 3)
        float32, and their category ids on the training device."""
        chosen = [self.train_samples[i] for i in batch.indices]
        pairs = [augment(s, self.train, self.config.input_points, batch.rng) for s in chosen]
        category = torch.tensor([category_id(s.category) for s in chosen], device=self.train.device)
        return chosen, np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]), category

    def loss(self, network: CanonicalCoordNet, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        chosen, world, canonical, category = self.augmented(batch)
        device = self.train.device
        target = torch.from_numpy(canonical).to(device)
        predicted, _ = network(torch.from_numpy(world).to(device), category)
        loss = coordinate_loss(predicted, target, [s.group for s in chosen]).mean()
        return loss, {"train_loss": float(loss.detach())}

    def validate(self, network: CanonicalCoordNet) -> dict[str, float]:
        poses = validation_poses(
            network, self.val_samples, self.config.input_points, PoseEstimateConfig(), self.train.device
        )
        return pose_figures(poses, self.val_samples)

    def summary(self, record: dict) -> str:
        return (
            f"loss {record['train_loss']:.3f} | val 10deg5cm {record['val_10deg5cm']:.1f}%, "
            f"5deg2cm {record['val_5deg2cm']:.1f}%, median {record['val_rotation_deg']:.1f} deg "
            f"{record['val_translation_mm']:.1f} mm"
        )
