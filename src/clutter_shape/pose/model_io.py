"""Pose model files: weights, configuration and categories, loaded with
``torch.load(weights_only=True)`` (a model file cannot run code)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torch import nn

from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.pose.config import PoseNetConfig
from clutter_shape.pose.network import CanonicalCoordNet
from clutter_shape.torch_io import building_network, check_device, cpu_state, read_model_file, save_torch

FORMAT = "clutter-shape-pose/1"
SHIPPED_POSE_MODEL = Path(__file__).parent / "data" / "pose_model.pt"
"""The model ``estimate --pose estimated`` uses by default (made by ``train pose``)."""


@dataclass(frozen=True, eq=False)
class PoseModel:
    network: CanonicalCoordNet
    config: PoseNetConfig
    training: dict


def save_pose_network(
    path: Path, format: str, network: nn.Module, config: PoseNetConfig, training: dict, **extra
) -> None:
    """A pose network's model file: weights, configuration, categories, its training record and
    ``extra`` entries (JSON-like)."""
    payload = {
        "format": format,
        "config": config.to_json(),
        "categories": list(CATEGORY_NAMES),
        "state_dict": cpu_state(network),
        "training": training,
        **extra,
    }
    save_torch(path, payload)


def load_pose_network(
    path: Path, format: str, what: str, build: Callable[[PoseNetConfig, int], nn.Module], device: str
) -> tuple[nn.Module, PoseNetConfig, dict]:
    """The network ``build(config, categories)`` of a model file with its weights, in eval mode
    on ``device``, its configuration and the whole payload."""
    check_device(device)
    payload = read_model_file(path, format, what)
    with building_network(path, what):
        config = PoseNetConfig.from_json(payload["config"])
        network = build(config, len(payload["categories"]))
        network.load_state_dict(payload["state_dict"])
    network.to(device).eval()
    return network, config, payload


def save_pose_model(path: Path, network: CanonicalCoordNet, config: PoseNetConfig, training: dict) -> None:
    save_pose_network(path, FORMAT, network, config, training)


def load_pose_model(path: Path | None = None, device: str = "cpu") -> PoseModel:
    """The network of a pose model file (default: the shipped one), in eval mode on ``device``."""
    path = Path(path) if path is not None else SHIPPED_POSE_MODEL
    network, config, payload = load_pose_network(path, FORMAT, "pose model", CanonicalCoordNet, device)
    return PoseModel(network, config, payload.get("training", {}))  # type: ignore[arg-type]
