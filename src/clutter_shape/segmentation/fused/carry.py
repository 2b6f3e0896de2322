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

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import ViewData, load_scene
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


def pool_point_features(features: torch.Tensor, cells: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """Per-point features (n, D) and their cells in K views (``feature_cells``) -> (K, D + 1,
    h, w): the mean feature of each cell's points, then a channel that is 1 where the cell
    holds a point and 0 where none falls (there the features are 0, and the fused network
    puts its learned empty feature, ``network.FusedContext``)."""
    views, n = cells.shape
    if features.shape[0] != n:
        raise ValueError(f"{features.shape[0]} point features for {n} points")
    height, width = shape
    per_view = height * width
    view, point = torch.nonzero(cells >= 0, as_tuple=True)
    slot = view * per_view + cells[view, point]
    sums = features.new_zeros((views * per_view, features.shape[1])).index_add_(0, slot, features[point])
    counts = features.new_zeros(views * per_view).index_add_(0, slot, features.new_ones(len(slot)))
    pooled = torch.cat([sums / counts.clamp_min(1.0)[:, None], (counts > 0).to(features.dtype)[:, None]], dim=1)
    return pooled.reshape(views, height, width, -1).permute(0, 3, 1, 2)


def point_context(
    points_world: np.ndarray,
    embedding: np.ndarray,
    views: list[ViewData],
    cells: tuple[int, int],
    config: ProjectionConfig | None = None,
) -> np.ndarray:
    """(K, D + 1, h, w) float16: the point network's ``embedding`` (n, D) of the fused cloud
    ``points_world`` pooled into every view's feature cells (``pool_point_features``), as
    the fused network's context input takes it (and ``ViewImage.context`` stores it)."""
    found = torch.from_numpy(feature_cells(points_world, views, cells, config))
    pooled = pool_point_features(torch.from_numpy(np.asarray(embedding, dtype=np.float32)), found, cells)
    return pooled.numpy().astype(np.float16)


def scene_contexts(
    scene_dirs: list[Path], point_model: Path | None, cells: tuple[int, int], device: str, progress: bool
) -> list[np.ndarray]:
    """``point_context`` of every view of every scene, view by view in scene order (as
    ``rgb.data.load_view_images`` lists the views): each scene fused once, the point
    network (``point_model``, default the shipped one) run once on its cloud."""
    from clutter_shape.segmentation.predict import PointSegmenter

    segmenter = PointSegmenter(point_model, device)
    out = []
    for scene_dir in tqdm(scene_dirs, desc="point features", unit="scene", disable=not progress):
        scene = load_scene(scene_dir)
        cloud = fuse_scene(scene, with_labels=False)
        embedding = segmenter.outputs(cloud.points, cloud.colors).embedding
        out.extend(point_context(cloud.points, embedding, scene.views, cells))
    return out
