"""The Context-Prior layer of the fusion: a pixel affinity from fused 2D and point features,
and the intra- and inter-object context it gathers.

After Context Prior (Yu et al., CVPR 2020): the features X (here the 2D network's stride-8
map with the point features carried into the view, ``carry.pool_point_features``) go through an
aggregation module (a fully separable k x 1 then 1 x k convolution, a wide receptive field
at little cost), then a 1 x 1 convolution with N = h * w output channels gives each cell's
row of the prior map: A (N x N) = sigmoid of it, so a_ij says how likely cells i and j show
one object. The paper's context features are

    Y_intra = A R(X),    Y_inter = (1 - A) R(X),

concatenated with X. Where we differ, and why:

- Context Prior divides both products by N; we divide each row by its own weight
  (sum_j a_ij, or sum_j (1 - a_ij)), so Y_intra is the mean feature of a cell's object and
  Y_inter that of the rest of the view, whatever the object's size: a small object's intra
  feature would otherwise be all but zero.
- The concatenation goes through a 1 x 1 convolution back to the width of the 2D features
  and is added to them, its last layer starting at zero: a fused network built on a trained
  RGB network starts out computing exactly what that network does, and training adds the
  context from there.
"""

from __future__ import annotations

import torch
from torch import nn

from clutter_shape.segmentation.rgb.network import conv_bn


def gather_context(affinity: torch.Tensor, value: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Y_intra and Y_inter of (B, N, N) affinity and (B, N, C) cell features, each row divided
    by its weight: (B, N, C) the affinity-weighted mean feature of a cell's object, and that of
    the rest. (1 - A) R(X) is computed as the column sum of R(X) less A R(X): one product."""
    together = torch.bmm(affinity, value)
    intra = together / affinity.sum(dim=2, keepdim=True).clamp_min(1e-6)
    rest = (value.sum(dim=1, keepdim=True) - together) / (1 - affinity).sum(dim=2, keepdim=True).clamp_min(1e-6)
    return intra, rest


class Aggregation(nn.Module):
    """Context Prior's aggregation module: a 3x3 reduction, then k x 1 and 1 x k convolutions
    per channel group (the fully separable form), batch norm and ReLU."""

    def __init__(self, c_in: int, c_out: int, kernel: int):
        super().__init__()
        self.reduce = conv_bn(c_in, c_out)
        pad = kernel // 2
        self.spatial = nn.Sequential(
            nn.Conv2d(c_out, c_out, (kernel, 1), padding=(pad, 0), groups=c_out, bias=False),
            nn.Conv2d(c_out, c_out, (1, kernel), padding=(0, pad), groups=c_out, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.spatial(self.reduce(x))


class ContextPrior(nn.Module):
    """(B, C_2d, h, w) 2D features and (B, C_ctx, h, w) context features (the point features
    in the view; none for the ablation that learns the affinity from the 2D features alone)
    -> the 2D features with the gathered context added, and the prior map's logits (B, N, N).

    ``cells`` = (h, w) is fixed by the 2D network's input size (30 x 40 at 240 x 320), since
    the prior convolution has one output channel per cell."""

    def __init__(self, c_2d: int, c_context: int, cells: tuple[int, int], width: int, kernel: int):
        super().__init__()
        self.cells = cells
        self.aggregate = Aggregation(c_2d + c_context, width, kernel)
        n = cells[0] * cells[1]
        self.prior = nn.Sequential(nn.Conv2d(width, n, 1, bias=False), nn.BatchNorm2d(n))
        self.out = nn.Sequential(conv_bn(c_2d + 2 * width, c_2d), nn.Conv2d(c_2d, c_2d, 1))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)

    def forward(self, features: torch.Tensor, context: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        b, _, h, w = features.shape
        if (h, w) != self.cells:
            raise ValueError(f"the prior map is built for {self.cells} cells, the features have {(h, w)}")
        x = features if context is None else torch.cat([features, context.to(features.dtype)], dim=1)
        value = self.aggregate(x)  # (B, width, h, w)
        logits = self.prior(value).flatten(2).transpose(1, 2)  # (B, N, N): row i is cell i's affinity
        intra, inter = gather_context(torch.sigmoid(logits), value.flatten(2).transpose(1, 2))
        gathered = torch.cat([intra, inter], dim=2).transpose(1, 2).reshape(b, -1, h, w)
        fused = features + self.out(torch.cat([features, gathered.to(features.dtype)], dim=1))
        return fused, logits
