"""The fused network: the RGB branch's 2D network with the Context-Prior layer in its context
slot, fed by the point features carried into each view.

Built this way, a fused network holds every weight of an RGB network under the same names
(plus ``context.*``), so it starts from a trained RGB model (``load_rgb_weights``) and, with
the prior layer's output starting at zero, computes exactly what that model computes before
fine-tuning begins.
"""

from __future__ import annotations

import torch
from torch import nn

from clutter_shape.segmentation.fused.config import FusionConfig
from clutter_shape.segmentation.fused.prior import ContextPrior
from clutter_shape.segmentation.rgb.config import ImageNetConfig
from clutter_shape.segmentation.rgb.network import ImageInstanceNet

STRIDE = 8
"""The 2D network's context level: the stride-8 FPN map the prior layer works on."""


def context_cells(network: ImageNetConfig) -> tuple[int, int]:
    """(h, w) feature cells of the context level for the network's input size."""
    if network.height % STRIDE or network.width % STRIDE:
        raise ValueError(f"the network input {network.width} x {network.height} is not a multiple of {STRIDE}")
    return network.height // STRIDE, network.width // STRIDE


class FusedContext(nn.Module):
    """(B, fpn, h, w) 2D features and (B, D + 1, h, w) pooled point features with their
    occupancy channel (``carry.pool_point_features``; ignored for the image-only ablation)
    -> the fused features and {"affinity": (B, N, N) logits}. Cells no point reaches take
    the learned ``empty`` feature."""

    def __init__(self, network: ImageNetConfig, fusion: FusionConfig):
        super().__init__()
        self.points = fusion.context == "points"
        self.empty = nn.Parameter(torch.zeros(fusion.point_features)) if self.points else None
        c_context = fusion.point_features if self.points else 0
        self.prior = ContextPrior(network.fpn, c_context, context_cells(network), fusion.width, fusion.kernel)

    def forward(
        self, features: torch.Tensor, context: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        carried = None
        if self.points:
            if context is None:
                raise ValueError("the fused network needs the point features of every view (context)")
            occupied = context[:, -1:].to(features.dtype)
            carried = occupied * context[:, :-1].to(features.dtype) + (1 - occupied) * self.empty[None, :, None, None]
        fused, logits = self.prior(features, carried)
        return fused, {"affinity": logits}


class FusedImageNet(ImageInstanceNet):
    """``ImageInstanceNet`` with ``FusedContext`` in its context slot."""

    def __init__(self, config: ImageNetConfig, num_categories: int, fusion: FusionConfig):
        super().__init__(config, num_categories)
        self.fusion = fusion
        self.context = FusedContext(config, fusion)
        self.to(memory_format=self.memory_format)


def load_rgb_weights(network: FusedImageNet, state: dict[str, torch.Tensor]) -> None:
    """Every weight of a trained RGB network (``state``) into ``network``; only the context
    layer keeps its initial values. A state that is not an RGB network of the same shape is
    refused (``RuntimeError`` from ``load_state_dict``, or a ValueError naming the keys)."""
    missing, unexpected = network.load_state_dict(state, strict=False)
    stray = [k for k in missing if not k.startswith("context.")] + list(unexpected)
    if stray:
        raise ValueError(f"not the weights of an RGB network of this shape: {', '.join(stray[:4])}")
