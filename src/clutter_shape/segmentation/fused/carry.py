"""Carrying the point network's per-point features into every view (the fusion's first step).

The 2D network's context features live at stride 8 of its input (30 x 40 cells at 240 x
320), the point network's embedding (``PointOutputs.embedding``) on the fused cloud. Each
cloud point a view sees (``geometry.projection``'s depth test at the view's full
resolution, so an occluded point never lends its features to the object in front of it)
falls in one feature cell; a cell's feature is the mean embedding of its points. Cells no
point reaches (no depth, the table cut away, thin structures the sensor missed) take a
learned empty feature, so the network can tell "no geometry here" from a real feature.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from clutter_shape.dataset.reader import ViewData
from clutter_shape.geometry.projection import ProjectionConfig, project_to_view


def feature_cells(
    points_world: np.ndarray,
    views: list[ViewData],
    cells: tuple[int, int],
    config: ProjectionConfig | None = None,
) -> np.ndarray:
    """(K, n) int64: the flat feature cell (row * width + column of a ``cells`` = (height,
    width) grid over each view's image) that each of the (n, 3) world points falls in when
    view k sees it, -1 where it does not (outside the image, occluded, or no depth there).

    The grid divides the image evenly (the views are 480 x 640 and the 2D network's stride-8
    map of its 240 x 320 input is 30 x 40: 16 pixels a cell); an image whose size is not a
    multiple of the grid is refused rather than binned unevenly."""
    height, width = cells
    out = np.full((len(views), len(points_world)), -1, dtype=np.int64)
    for k, view in enumerate(views):
        camera = view.camera
        if camera.height % height or camera.width % width:
            raise ValueError(
                f"view {view.view_id}: a {camera.width} x {camera.height} image does not divide into "
                f"{width} x {height} feature cells"
            )
        seen = project_to_view(points_world, camera, view.depth, config)
        visible = np.flatnonzero(seen.visible)
        rows, cols = np.divmod(seen.pixels[visible], camera.width)
        out[k, visible] = (rows // (camera.height // height)) * width + cols // (camera.width // width)
    return out


class PointsInViews(nn.Module):
    """Per-point features (n, D) and their cells in K views (``feature_cells``) -> (K, D, h, w)
    feature maps: the mean feature of each cell's points, the learned ``empty`` feature
    where a cell has none."""

    def __init__(self, channels: int):
        super().__init__()
        self.empty = nn.Parameter(torch.zeros(channels))

    def forward(self, features: torch.Tensor, cells: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
        views, n = cells.shape
        if features.shape[0] != n:
            raise ValueError(f"{features.shape[0]} point features for {n} points")
        height, width = shape
        per_view = height * width
        view, point = torch.nonzero(cells >= 0, as_tuple=True)
        slot = view * per_view + cells[view, point]
        sums = features.new_zeros((views * per_view, features.shape[1])).index_add_(0, slot, features[point])
        counts = features.new_zeros(views * per_view).index_add_(0, slot, features.new_ones(len(slot)))
        mean = sums / counts.clamp_min(1.0)[:, None]
        filled = torch.where((counts > 0)[:, None], mean, self.empty.to(features.dtype)[None])
        return filled.reshape(views, height, width, -1).permute(0, 3, 1, 2)
