"""One training engine: split loading, seeding, schedule, checkpoints and resume, validation
hooks, data-parallel steps under torchrun (see docs/training.md). Used by every learned
stage (segmentation, shape, pose)."""

from clutter_shape.training.checkpoint import CHECKPOINT_FORMAT, checkpoint_path
from clutter_shape.training.engine import Batch, EpochHooks, Epochs, Fit, Once, Run, Trained, fit

__all__ = [
    "CHECKPOINT_FORMAT",
    "Batch",
    "EpochHooks",
    "Epochs",
    "Fit",
    "Once",
    "Run",
    "Trained",
    "checkpoint_path",
    "fit",
]
