"""One training engine: split loading, seeding, schedule, checkpoints and resume, validation
hooks (see docs/training.md). Used by the learned stages (segmentation, shape)."""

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
