"""Torch plumbing shared by every trained stage: devices, atomic saves, model files
(training itself: ``clutter_shape.training``)."""

from __future__ import annotations

import io
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from clutter_shape.atomic_io import atomic_write
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES


def cpu_state(module: torch.nn.Module) -> dict:
    """A module's state dict on the CPU (model files load anywhere)."""
    return {k: v.detach().cpu() for k, v in module.state_dict().items()}


def save_torch(path: Path, payload: dict) -> None:
    """``torch.save`` to ``path`` atomically (a killed run never leaves half a file)."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as handle:
        handle.write(buffer.getvalue())


def check_device(device: str) -> None:
    """Raise ClutterShapeError unless torch can use ``device`` ("cpu", "cuda", "cuda:1", ...)."""
    try:
        parsed = torch.device(device)
    except RuntimeError:
        raise ClutterShapeError(f"--device {device!r}: expected cpu, cuda or cuda:N") from None
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ClutterShapeError(f"--device {device}: torch sees no CUDA device (torch {torch.__version__})")
    if parsed.type not in ("cpu", "cuda"):
        raise ClutterShapeError(f"--device {device!r}: expected cpu, cuda or cuda:N")


def read_model_file(path: Path, file_format: str, kind: str = "model file") -> dict:
    """The checked payload of a model file: readable with ``weights_only=True`` (a model file
    cannot run code), of ``file_format``, trained on a prefix of today's category list.
    ``kind`` names the file in error messages."""
    path = Path(path)
    if not path.is_file():
        raise ClutterShapeError(f"{kind} not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for damaged files
        raise ClutterShapeError(f"cannot read {kind} {path}: {str(exc).splitlines()[0][:200]}") from None
    if not isinstance(payload, dict) or payload.get("format") != file_format:
        raise ClutterShapeError(f"{path} is not a {file_format} model file")
    categories = payload.get("categories")
    if not isinstance(categories, list) or categories != list(CATEGORY_NAMES[: len(categories)]):
        raise ClutterShapeError(f"{path} was trained on other categories: {categories}")
    return payload


@contextmanager
def building_network(path: Path, kind: str) -> Iterator[None]:
    """Around building a network from a model file's payload: what a payload of another
    network raises (a missing key, a wrong shape) becomes a one-line ClutterShapeError
    naming ``kind`` and ``path``."""
    try:
        yield
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        reason = str(exc).splitlines()[0][:200]
        raise ClutterShapeError(f"{kind} {path} does not fit the network: {reason}") from None
