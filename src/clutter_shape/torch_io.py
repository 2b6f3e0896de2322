"""Torch plumbing shared by every trained stage: devices, atomic saves, checkpoints,
deterministic training."""

from __future__ import annotations

import contextlib
import io
import operator
from collections.abc import Callable, Iterator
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


def checkpoint_path(out: Path) -> Path:
    """Where training writes its checkpoint for model file ``out``."""
    return out.with_name(out.name + ".checkpoint")


def load_checkpoint(path: Path) -> dict:
    """A training checkpoint (our own file: it loads fully), or {} when there is none yet.
    Loaded on the CPU, so the RNG state stays a CPU tensor whatever the device."""
    if not path.is_file():
        return {}
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds for damaged files
        raise ClutterShapeError(f"cannot read checkpoint {path} (delete it to start afresh): {exc}") from None
    if not isinstance(state, dict):
        raise ClutterShapeError(f"{path} is not a checkpoint (delete it to start afresh)")
    return state


@contextlib.contextmanager
def deterministic() -> Iterator[None]:
    """Scatter-style backward passes (neighbour gathers, max-pooling) otherwise add in a
    thread-dependent order, and a seed would give a close but not identical model."""
    before = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before)


def resume(
    checkpoint: Path,
    settings: dict,
    network: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: object,
    same_run: Callable[[dict, dict], bool] = operator.eq,
) -> tuple[dict, list[dict], int]:
    """Continue from ``checkpoint`` when there is one: weights, optimizer, schedule and RNG are
    restored. Returns (the checkpoint's state or {}, history, epochs done). A checkpoint of a
    run with other settings (``same_run(saved, settings)`` false) is refused."""
    state = load_checkpoint(checkpoint)
    if not state:
        return state, [], 0
    if not same_run(state.get("settings", {}), settings):
        raise ClutterShapeError(f"{checkpoint} belongs to a run with other settings; delete it to start afresh")
    try:
        network.load_state_dict(state["network"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])  # type: ignore[attr-defined]
        torch.set_rng_state(state["torch_rng"])
        return state, list(state["history"]), int(state["epoch"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        reason = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise ClutterShapeError(f"cannot resume from {checkpoint} ({reason}); delete it to start afresh") from None


def training_state(
    settings: dict,
    network: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: object,
    history: list[dict],
    **extra: object,
) -> dict:
    """What a checkpoint holds after an epoch (``resume`` reads it back)."""
    return {
        "settings": settings,
        "network": network.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),  # type: ignore[attr-defined]
        "torch_rng": torch.get_rng_state(),
        "history": history,
        "epoch": len(history),
        **extra,
    }


def one_cycle(
    network: torch.nn.Module, learning_rate: float, weight_decay: float, total_steps: int
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.OneCycleLR]:
    """AdamW with a one-cycle schedule (10% warm-up), as every stage trains."""
    optimizer = torch.optim.AdamW(network.parameters(), lr=learning_rate, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=learning_rate, total_steps=total_steps, pct_start=0.1
    )
    return optimizer, scheduler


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
