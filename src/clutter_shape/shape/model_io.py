"""Shape model files: weights, configuration, categories and the templates the network
was trained with (so a model and its templates can never disagree).

They load with ``torch.load(weights_only=True)``: a model file cannot run code.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.shape.config import RegressorConfig
from clutter_shape.shape.regressor import ShapeRegressor, TemplateBank
from clutter_shape.shape.templates import Template, template_from_key
from clutter_shape.torch_io import building_network, check_device, cpu_state, read_model_file, save_torch

FORMAT = "clutter-shape-shape/1"
SHIPPED_SHAPE_MODEL = Path(__file__).parent / "data" / "shape_regressor.pt"
"""The model ``estimate`` uses by default (made by ``train shape``)."""


@dataclass(frozen=True, eq=False)
class ShapeModel:
    network: ShapeRegressor
    templates: dict[str, Template]
    config: RegressorConfig
    training: dict

    def bank(self, sample_count: int, seed: int = 0) -> TemplateBank:
        return TemplateBank(self.templates, self.config.template_points, sample_count, seed)


def save_shape_model(
    path: Path, network: ShapeRegressor, config: RegressorConfig, templates: dict[str, Template], training: dict
) -> None:
    payload = {
        "format": FORMAT,
        "config": config.to_json(),
        "categories": list(CATEGORY_NAMES),
        "templates": {
            name: {"vertices": torch.from_numpy(t.vertices.copy()), "faces": torch.from_numpy(t.faces.copy())}
            for name, t in templates.items()
        },
        "state_dict": cpu_state(network),
        "training": training,
    }
    save_torch(path, payload)


def load_shape_model(path: Path | None = None, device: str = "cpu") -> ShapeModel:
    """The regressor of a model file (default: the shipped one), in eval mode on ``device``."""
    check_device(device)
    path = Path(path) if path is not None else SHIPPED_SHAPE_MODEL
    payload = read_model_file(path, FORMAT, "shape model")
    categories = payload["categories"]
    with building_network(path, "shape model"):
        config = RegressorConfig.from_json(payload["config"])
        templates = {
            name: template_from_key(name, entry["vertices"].numpy(), entry["faces"].numpy())
            for name, entry in payload["templates"].items()
        }
        network = ShapeRegressor(config, len(categories))
        network.load_state_dict(payload["state_dict"])
    network.to(device).eval()
    return ShapeModel(network, templates, config, payload.get("training", {}))
