"""Rows of a tuning table: one setting scored on several validation sets.

The tuning stages (the point model's grouping, the RGB branch's merging) score every
setting of a grid on each validation set (``Run.tune_dirs``) and keep the best mean mAP,
then mean AP50, so that a setting holds across sets (one sensor and another, say)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np


class _Scored(Protocol):
    mAP: float
    AP50: float


def tuning_row(
    key: str, settings: dict, per_set: Sequence[_Scored], say: Callable[[str], None]
) -> tuple[dict, tuple[float, float]]:
    """The table row of ``settings`` (its settings, mean mAP and AP50, each set's mAP), printed
    under ``key``, and its rank (mean mAP, mean AP50) for ``max``."""
    mean_map = float(np.mean([r.mAP for r in per_set]))
    mean_ap50 = float(np.mean([r.AP50 for r in per_set]))
    each = " / ".join(f"{100 * r.mAP:.1f}" for r in per_set)
    say(f"{key}: val mAP {100 * mean_map:.1f} ({each}), AP50 {100 * mean_ap50:.1f}")
    row = {**settings, "mAP": mean_map, "AP50": mean_ap50, "mAP_per_set": [float(r.mAP) for r in per_set]}
    return row, (mean_map, mean_ap50)
