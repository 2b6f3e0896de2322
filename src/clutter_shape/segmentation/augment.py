"""Augmentations shared by the point network's trainers (backbone and proposal refiner)."""

from __future__ import annotations

import numpy as np


def is_identity(stretch_range: tuple[float, float]) -> bool:
    low, high = stretch_range
    return low == high == 1.0


def stretch_factors(rng: np.random.Generator, stretch_range: tuple[float, float]) -> np.ndarray:
    """(3,) per-axis stretch factors drawn log-uniformly from the range, x and y alike half
    the time (a uniformly bigger footprint as often as a longer or a wider one)."""
    low, high = stretch_range
    factors = np.exp(rng.uniform(np.log(low), np.log(high), 3))
    if rng.random() < 0.5:
        factors[1] = factors[0]
    return factors
