"""A light Yolact-style instance-segmentation network, trained from scratch.

Yolact (Bolya et al., ICCV 2019) splits instance masks into k image-wide *prototype*
masks and per-instance *coefficients*: mask = sigmoid(coefficients . prototypes), cropped
to the instance's box. Here:

- backbone: five strided stages with a residual block each, then a small FPN;
- ``context``: a slot in front of the prototype head (identity by default) where the
  affinity fusion adds intra- and inter-class context features (Context Prior style) without
  touching the rest of the network;
- prototype head: on the finest FPN level, upsampled with a skip from the stem to stride 2;
- prediction head (stride 8, anchor-free, CenterNet-style): a category heatmap of instance
  centres, box size and centre offset, and the k mask coefficients.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from clutter_shape.segmentation.rgb.config import ImageNetConfig


def conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class Residual(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(
            conv_bn(channels, channels), nn.Conv2d(channels, channels, 3, 1, 1, bias=False), nn.BatchNorm2d(channels)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.body(x))


class ContextSlot(nn.Module):
    """Where context features join the finest FPN level before the prototype head. The
    identity by default; the affinity fusion (``segmentation.fused.network``) puts a module
    here that takes the feature map and a context input (the point features carried into the
    view) and returns the fused map with extra outputs (its affinity logits)."""

    def forward(
        self, features: torch.Tensor, context: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return features, {}


class ImageInstanceNet(nn.Module):
    """(B, 3 or 4, H, W) image -> prototypes, heatmap, box, offset and coefficients."""

    def __init__(self, config: ImageNetConfig, num_categories: int):
        super().__init__()
        self.config = config
        c = config.channels
        stages, c_in = [], config.input_channels
        for level, width in enumerate(c):
            # No residual block at stride 2: at 120x160 it would cost as much as the rest.
            stages.append(
                conv_bn(c_in, width, stride=2)
                if level == 0
                else nn.Sequential(conv_bn(c_in, width, 2), Residual(width))
            )
            c_in = width
        self.stages = nn.ModuleList(stages)
        f = config.fpn
        self.lateral = nn.ModuleList([nn.Conv2d(width, f, 1) for width in c[2:]])
        self.smooth = conv_bn(f, f)
        self.context = ContextSlot()
        fine = f // 2  # the stride-2 part of the prototype head is thinner: it runs on 120x160
        self.proto_body = nn.Sequential(conv_bn(f, f), conv_bn(f, f), nn.Conv2d(f, fine, 1))
        self.proto_skip = nn.Conv2d(c[0], fine, 1)
        self.proto_out = nn.Sequential(conv_bn(fine, fine), nn.Conv2d(fine, config.prototypes, 1))
        self.head = nn.Sequential(conv_bn(f, f), conv_bn(f, f))
        self.heatmap = nn.Conv2d(f, num_categories, 1)
        nn.init.constant_(self.heatmap.bias, -2.19)  # CenterNet: start at p = 0.1
        self.box = nn.Conv2d(f, 4, 1)  # log width, log height (in cells), centre offset (cells)
        self.coefficients = nn.Conv2d(f, config.prototypes, 1)
        # Channels-last weights and activations: oneDNN's convolutions on CPU (and cuDNN's
        # tensor-core ones) run faster in this layout; the function is the same
        # (`benchmarks/rgb_step.py` times both layouts).
        self.memory_format = torch.channels_last
        self.to(memory_format=self.memory_format)

    def forward(self, image: torch.Tensor, context: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        features = []
        x = image.contiguous(memory_format=self.memory_format)
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        top = self.lateral[-1](features[-1])
        for level in (1, 0):  # top-down to stride 8
            lateral = self.lateral[level](features[level + 2])
            top = lateral + F.interpolate(top, size=lateral.shape[-2:], mode="nearest")
        p3, extra = self.context(self.smooth(top), context)
        proto = self.proto_body(p3)
        proto = F.interpolate(proto, size=features[0].shape[-2:], mode="bilinear", align_corners=False)
        proto = self.proto_out(proto + self.proto_skip(features[0]))
        head = self.head(p3)
        return {
            "prototypes": F.relu(proto),
            "heatmap": self.heatmap(head),
            "box": self.box(head),
            "coefficients": torch.tanh(self.coefficients(head)),
            **extra,
        }


def assemble_masks(prototypes: torch.Tensor, coefficients: torch.Tensor) -> torch.Tensor:
    """Yolact's mask assembly: (k, h, w) prototypes and (n, k) coefficients -> (n, h, w) logits."""
    return torch.einsum("khw,nk->nhw", prototypes, coefficients)
