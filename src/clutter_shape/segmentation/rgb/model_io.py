"""RGB model files: the 2D network's weights, the mask classifier's where it was trained,
their settings and the category list (loaded with ``torch.load(weights_only=True)``, so a
model file cannot run code)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import RGBSegConfig
from clutter_shape.segmentation.rgb.naming import MaskClassifier
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.torch_io import check_device, cpu_state, read_model_file, save_torch

FORMAT = "clutter-shape-rgb-segmentation/1"
SHIPPED_RGB_MODEL = Path(__file__).parent.parent / "data" / "rgb_segmentation.pt"
"""The model ``segment --method rgb`` uses by default (made by ``train segmentation --method rgb``)."""
SHIPPED_FUSED_MODEL = Path(__file__).parent.parent / "data" / "fused_segmentation.pt"
"""The model ``segment --method fused`` uses by default (made by ``train segmentation --method fused``)."""
SHIPPED = {"rgb": SHIPPED_RGB_MODEL, "fused": SHIPPED_FUSED_MODEL}


def build_network(config: RGBSegConfig, num_categories: int) -> ImageInstanceNet:
    """The 2D network of an RGB model, or the fused network where ``config.fusion`` is set."""
    if config.fusion is None:
        return ImageInstanceNet(config.network, num_categories)
    from clutter_shape.segmentation.fused.network import FusedImageNet

    return FusedImageNet(config.network, num_categories, config.fusion)


@dataclass(frozen=True, eq=False)
class RGBModel:
    network: ImageInstanceNet
    config: RGBSegConfig
    training: dict
    classifier: MaskClassifier | None = None
    """The mask classifier (``segmentation.rgb.naming``); None in files written before it."""


def save_rgb_model(
    path: Path,
    network: ImageInstanceNet,
    config: RGBSegConfig,
    training: dict,
    classifier: MaskClassifier | None = None,
) -> None:
    payload = {
        "format": FORMAT,
        "method": "rgb" if config.fusion is None else "fused",
        "config": config.to_json(),
        "categories": list(CATEGORY_NAMES),
        "state_dict": cpu_state(network),
        "training": training,
    }
    if classifier is not None:
        payload["classifier_state_dict"] = cpu_state(classifier)
    save_torch(path, payload)


def load_rgb_model(path: Path | None = None, device: str = "cpu", method: str = "rgb") -> RGBModel:
    """The model file ``path``; without one, the shipped model of ``method`` ("rgb" or "fused")."""
    check_device(device)
    shipped = SHIPPED[method]
    if path is None and not shipped.is_file():
        raise ClutterShapeError(
            f"the shipped {method} model {shipped} is missing (reinstall the package, or train one with "
            f"clutter-shape train segmentation DATASET --method {method} --out MODEL and pass --model MODEL)"
        )
    path = Path(path) if path is not None else shipped
    payload = read_model_file(path, FORMAT)
    categories = payload["categories"]
    try:
        config = RGBSegConfig.from_json(payload["config"])
        network = build_network(config, len(categories))
        network.load_state_dict(payload["state_dict"])
        classifier = None
        if "classifier_state_dict" in payload:
            classifier = MaskClassifier(config.network.input_channels + 1, len(categories), config.naming)
            classifier.load_state_dict(payload["classifier_state_dict"])
            classifier.to(device).eval()
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        reason = str(exc).splitlines()[0][:200]
        raise ClutterShapeError(f"model file {path} does not fit the network: {reason}") from None
    network.to(device).eval()
    return RGBModel(network, config, payload.get("training", {}), classifier)
