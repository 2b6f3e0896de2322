"""A scene's fused observed cloud (spec section 4), read from its views, and the same cloud
with its ground truth attached for training and evaluation.

``fuse_scene`` reads and back-projects the views and hands the points to
``geometry.pointcloud.fuse_views``. It attaches the ground-truth instance labels of the
visible masks only when asked (``with_labels=True``): a predictor's cloud carries none, so
new code cannot learn from the truth by accident. ``load_sample`` is the cloud with its
labels and their categories, the one place training and evaluation read that truth from.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clutter_shape.dataset.reader import SceneData, ViewData, load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud, FusionConfig, fuse_views
from clutter_shape.objects.categories import category_id


def backproject_view(view: ViewData, with_labels: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (n, 3) float64, colours (n, 3) uint8 and labels (n,) int32 (-1 without
    ``with_labels``) of one view's valid pixels."""
    points, pixels = view.camera.backproject(view.depth)
    colors = view.rgb.reshape(-1, 3)[pixels]
    if with_labels:
        labels = view.labels.reshape(-1)[pixels]
    else:
        labels = np.full(len(pixels), -1, dtype=np.int32)
    return points, colors, labels


def fuse_scene(scene: SceneData, config: FusionConfig | None = None, with_labels: bool = False) -> FusedCloud:
    """The fused observed cloud of a scene, cropped to the configured workspace or to the
    scene's own (a capture's); with ``with_labels``, each point's ground-truth instance from
    the visible masks (-1 otherwise, and for a scene without masks)."""
    cloud, on_table = fuse_views((backproject_view(view, with_labels) for view in scene.views), config, scene.workspace)
    if on_table == 0:  # not even the table: the depth is in other units, or the cameras elsewhere
        depths = np.concatenate([view.depth[view.depth > 0] for view in scene.views])
        raise ClutterShapeError(
            f"{scene.path}: no measured depth falls on the workspace (median depth {np.median(depths):.3g} m with "
            f"depth_scale {scene.views[0].depth_scale:g}): is depth_scale right?"
        )
    return cloud


@dataclass(frozen=True, eq=False)
class CloudSample:
    """A scene's fused cloud with ground truth, as the network trains on it."""

    name: str
    points: np.ndarray
    """(n, 3) float32 metres."""
    colors: np.ndarray
    """(n, 3) uint8."""
    instance: np.ndarray
    """(n,) int32 ground-truth instance (scene_gt order), -1 for none."""
    instance_category: dict[int, int]
    """Category id of each ground-truth instance."""

    @property
    def semantic(self) -> np.ndarray:
        """(n,) int64 category per point, -1 where there is no instance."""
        lookup = np.full(max(self.instance_category, default=-1) + 2, -1, dtype=np.int64)
        for inst, cat in self.instance_category.items():
            lookup[inst] = cat
        return np.where(self.instance >= 0, lookup[np.maximum(self.instance, 0)], -1)

    @property
    def centre_offsets(self) -> np.ndarray:
        """(n, 3) float32 vector from each point to the centroid of its instance's points (0 for none)."""
        offsets = np.zeros_like(self.points)
        labelled = self.instance >= 0
        if np.any(labelled):
            ids = self.instance[labelled]
            counts = np.bincount(ids)
            sums = np.stack([np.bincount(ids, weights=self.points[labelled, j]) for j in range(3)], 1)
            centres = sums / np.maximum(counts, 1)[:, None]
            offsets[labelled] = centres[ids] - self.points[labelled]
        return offsets


def sample_from_cloud(name: str, cloud: FusedCloud, categories: dict[int, int]) -> CloudSample:
    return CloudSample(name, cloud.points, cloud.colors, cloud.labels, categories)


def load_sample(scene_dir: Path, fusion: FusionConfig | None = None) -> CloudSample:
    """Fuse one scene of our layout and attach its instance categories (training and evaluation)."""
    scene = load_scene(scene_dir)
    if scene.objects is None:
        raise ClutterShapeError(f"{scene_dir}: no scene_objects.json, so no ground-truth categories")
    cloud = fuse_scene(scene, fusion, with_labels=True)
    categories = {obj.inst_id: category_id(obj.category) for obj in scene.objects}
    return sample_from_cloud(scene.name, cloud, categories)


def load_samples(scene_dirs: list[Path], fusion: FusionConfig | None = None, threads: int = 2) -> list[CloudSample]:
    """Fuse many scenes (image decoding runs outside the GIL, so threads help)."""
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(lambda d: load_sample(d, fusion), scene_dirs))
