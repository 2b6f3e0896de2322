"""Training the FS-Net-style baseline (``pose.direct``) on the pose network's instances and
augmentation (``pose.train``'s hooks, another network and loss); validation poses and sizes
the validation instances and scores them with the spec's pose error and the size error (one
``training.Epochs`` stage: checkpoints and resume)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.pose.config import DIRECT_TRAIN, PoseNetConfig, PoseTrainConfig
from clutter_shape.pose.direct import DirectModel, DirectPoseNet, direct_loss, direct_poses, save_direct_model
from clutter_shape.pose.rigid_fit import umeyama
from clutter_shape.pose.train import _PoseHooks, fit_stage, open_run, pose_figures, world_points
from clutter_shape.shape.samples import ShapeSample
from clutter_shape.training import Batch


def true_extent(sample: ShapeSample) -> np.ndarray:
    """(3,) the instance's canonical bounding-box size (m), from its complete true surface."""
    return np.ptp(sample.truth, axis=0).astype(np.float64)


def mean_extents(samples: list[ShapeSample]) -> dict[str, list[float]]:
    """Each category's mean true extent over the training instances (the size prior); a
    category the training scenes lack gets a 10 cm cube."""
    by_category: dict[str, list[np.ndarray]] = {}
    for sample in samples:
        by_category.setdefault(sample.category, []).append(true_extent(sample))
    prior = {name: np.mean(values, axis=0).tolist() for name, values in by_category.items()}
    return {name: prior.get(name, [0.1, 0.1, 0.1]) for name in CATEGORY_NAMES}


def train_direct(
    dataset: Path,
    out: Path,
    train: PoseTrainConfig | None = None,
    config: PoseNetConfig | None = None,
    progress: bool = True,
) -> dict:
    """The baseline trained as ``train_pose`` trains the pose network, with the categories' mean
    extents as its size prior, written to ``out``."""
    train, config = train or DIRECT_TRAIN, config or PoseNetConfig()
    run, train_samples, val_samples = open_run(dataset, out, train, config, progress)
    prior = mean_extents(train_samples)
    hooks = _DirectHooks(train, config, train_samples, val_samples, prior)
    network, training = fit_stage(run, "direct", hooks, train)
    save_direct_model(out, DirectModel(network, config, prior, training))  # type: ignore[arg-type]
    return training


class _DirectHooks(_PoseHooks):
    """The pose network's instances and augmentation; the direct network, loss and validation."""

    def __init__(
        self,
        train: PoseTrainConfig,
        config: PoseNetConfig,
        train_samples: list[ShapeSample],
        val_samples: list[ShapeSample],
        prior: dict[str, list[float]],
    ):
        super().__init__(train, config, train_samples, val_samples)
        self.prior = prior

    def build(self) -> DirectPoseNet:  # type: ignore[override]
        return DirectPoseNet(self.config, len(CATEGORY_NAMES))

    def loss(self, network: DirectPoseNet, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:  # type: ignore[override]
        chosen, world, canonical, category = self.augmented(batch)
        _, rotation, translation = umeyama(canonical, world)  # the augmented instance's true pose
        log_size = np.log([true_extent(s) / np.asarray(self.prior[s.category]) for s in chosen])
        device = self.train.device
        out, centre = network(torch.from_numpy(world).to(device), category)
        as_tensor = [torch.from_numpy(a).float().to(device) for a in (rotation, translation, log_size)]
        loss = direct_loss(out, centre, *as_tensor, category).mean()
        return loss, {"train_loss": float(loss.detach())}

    def validate(self, network: DirectPoseNet) -> dict[str, float]:  # type: ignore[override]
        model = DirectModel(network, self.config, self.prior)
        poses, extents = [], []
        for start in range(0, len(self.val_samples), 64):
            chunk = self.val_samples[start : start + 64]
            clouds = [world_points(s) for s in chunk]
            found, sizes = direct_poses(model, clouds, [s.category for s in chunk], 0, self.train.device)
            poses.extend(found)
            extents.extend(sizes)
        size = np.array([np.abs(e - true_extent(s)).mean() for e, s in zip(extents, self.val_samples, strict=True)])
        return {**pose_figures(poses, self.val_samples), "val_size_mm": 1000 * float(np.median(size))}

    def summary(self, record: dict) -> str:
        return f"{super().summary(record)}, size {record['val_size_mm']:.1f} mm"
