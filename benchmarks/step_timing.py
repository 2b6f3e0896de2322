"""What the training-step benchmarks (``point_step.py``, ``rgb_step.py``) share: their
command line, and the timing of a loss, its backward pass and the optimiser step."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch

Prepared = TypeVar("Prepared")


def step_arguments(description: str, scenes: int) -> argparse.Namespace:
    """``SPLIT [--scenes N] [--steps N]``: the training scenes to read and the steps to time."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("split", type=Path, help="a split of training scenes, e.g. data/train")
    parser.add_argument("--scenes", type=int, default=scenes)
    parser.add_argument("--steps", type=int, default=scenes, help="timed training steps per form")
    return parser.parse_args()


def seconds_per_step(
    steps: int,
    prepare: Callable[[int], Prepared],
    loss: Callable[[Prepared], torch.Tensor],
    optimizer: torch.optim.Optimizer,
) -> float:
    """Mean seconds of ``loss(prepare(step))``, its backward pass and the optimiser step over
    ``steps`` steps; ``prepare`` is not timed, and a first warm-up step is not counted."""
    seconds = []
    for step in range(steps + 1):
        prepared = prepare(step)
        began = time.perf_counter()
        value = loss(prepared)
        optimizer.zero_grad()
        value.backward()
        optimizer.step()
        if step:
            seconds.append(time.perf_counter() - began)
    return float(np.mean(seconds))
