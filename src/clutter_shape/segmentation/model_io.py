"""Model files: one torch file with the weights, the configuration and the category list.

Model files load with ``torch.load(weights_only=True)``, so a model file cannot run code.
(Training checkpoints load the same way: see ``clutter_shape.training.checkpoint``.)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.config import PointSegConfig
from clutter_shape.segmentation.pointnet import PointSegNet
from clutter_shape.segmentation.refine import ProposalNet
from clutter_shape.torch_io import check_device, cpu_state, read_model_file, save_torch

FORMAT = "clutter-shape-segmentation/1"
SHIPPED_POINT_MODEL = Path(__file__).parent / "data" / "point_segmentation.pt"
"""The model `segment --method point` uses by default (made by `train segmentation`)."""


@dataclass(frozen=True, eq=False)
class PointModel:
    """A loaded point model: backbone, proposal refiner (None in older files), settings."""

    network: PointSegNet
    refiner: ProposalNet | None
    config: PointSegConfig
    training: dict


def save_model(
    path: Path, network: PointSegNet, config: PointSegConfig, training: dict, refiner: ProposalNet | None = None
) -> None:
    payload = {
        "format": FORMAT,
        "method": "point",
        "config": config.to_json(),
        "categories": list(CATEGORY_NAMES),
        "state_dict": cpu_state(network),
        "refiner_state_dict": None if refiner is None else cpu_state(refiner),
        "training": training,
    }
    save_torch(path, payload)


def load_model(path: Path, device: str = "cpu") -> PointModel:
    """The networks of a model file, in eval mode on ``device``."""
    check_device(device)
    path = Path(path)
    payload = read_model_file(path, FORMAT)
    try:
        config = PointSegConfig.from_json(payload["config"])
        network = PointSegNet(config.network, len(payload["categories"]))
        network.load_state_dict(payload["state_dict"])
        refiner = None
        if payload.get("refiner_state_dict") is not None:
            refiner = ProposalNet(len(payload["categories"]), config.refine.width, config.refine.local_geometry)
            refiner.load_state_dict(payload["refiner_state_dict"])
            refiner.to(device).eval()
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ClutterShapeError(
            f"model file {path} does not fit the network: {str(exc).splitlines()[0][:200]}"
        ) from None
    network.to(device).eval()
    return PointModel(network=network, refiner=refiner, config=config, training=payload.get("training", {}))
