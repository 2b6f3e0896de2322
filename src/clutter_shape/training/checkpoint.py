"""Training checkpoints: one torch file beside the model, rewritten atomically after every epoch.

A checkpoint holds only tensors and plain JSON-able values, so it loads with
``torch.load(weights_only=True)`` like a model file::

    {"format": CHECKPOINT_FORMAT, "settings": {...}, "seconds": float,
     "stages": {name: state of that stage}}

An epoch stage's state is its network, optimizer and schedule state, the torch RNG after
its last epoch, its history, its epoch count and its last validation metrics; a kept
one-shot stage's state is whatever it returned.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from pathlib import Path

import torch

from clutter_shape.errors import ClutterShapeError
from clutter_shape.torch_io import save_torch

CHECKPOINT_FORMAT = "clutter-shape-checkpoint/1"


def checkpoint_path(out: Path) -> Path:
    """Where training writes its checkpoint for model file ``out``."""
    return out.with_name(out.name + ".checkpoint")


def read_checkpoint(path: Path, settings: dict, same_run: Callable[[dict, dict], bool] = operator.eq) -> dict:
    """The checkpoint at ``path`` ({} when there is none yet), loaded on the CPU. A damaged
    file, or one of a run with other settings (``same_run(saved, settings)`` false), is
    refused with a one-line ClutterShapeError."""
    if not path.is_file():
        return {}
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for damaged files
        raise ClutterShapeError(f"cannot read checkpoint {path} ({_reason(exc)}); delete it to start afresh") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or "stages" not in state:
        raise ClutterShapeError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint; delete it to start afresh")
    if not same_run(state.get("settings", {}), settings):
        raise ClutterShapeError(f"{path} belongs to a run with other settings; delete it to start afresh")
    return state


def write_checkpoint(path: Path, settings: dict, stages: dict, seconds: float) -> None:
    save_torch(path, {"format": CHECKPOINT_FORMAT, "settings": settings, "seconds": seconds, "stages": stages})


def refuse_resume(path: Path, exc: Exception) -> ClutterShapeError:
    """The one-line error for a checkpoint whose contents do not fit the run."""
    return ClutterShapeError(f"cannot resume from {path} ({_reason(exc)}); delete it to start afresh")


def _reason(exc: Exception) -> str:
    return str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
