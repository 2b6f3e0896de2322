"""Prediction files (spec section 2): ``segmentation.npz`` of one scene."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clutter_shape.dataset.files import load_npz, save_npz
from clutter_shape.errors import ClutterShapeError

SEGMENTATION = "segmentation.npz"


def renumbered_labels(labels: np.ndarray, ids: np.ndarray | list[int]) -> np.ndarray:
    """``labels`` (any shape; instance ids, -1 none) with each id of ``ids`` replaced by its
    position in ``ids`` and every other label by -1 (int64): the one renumbering of instance
    labels that the segmentations, the estimates and the metrics all use."""
    ids = np.asarray(ids, dtype=np.int64)
    labels = np.asarray(labels)
    size = max(int(labels.max(initial=-1)), int(ids.max(initial=-1))) + 2
    remap = np.full(size, -1, dtype=np.int64)
    remap[ids] = np.arange(len(ids))
    return np.where(labels >= 0, remap[np.maximum(labels, 0)], -1)


@dataclass(frozen=True, eq=False)
class Segmentation:
    points: np.ndarray
    """(n, 3) float32 world metres: the fused observed cloud the method used."""
    instance: np.ndarray
    """(n,) int32 index into the instances, -1 = none."""
    category: np.ndarray
    """(n,) int32 category id per point, -1 = none."""
    instance_category: np.ndarray
    """(m,) int32."""
    instance_score: np.ndarray
    """(m,) float32 in 0..1, used to rank instances."""

    def validate(self, where: str, num_categories: int | None = None) -> None:
        """Raise ClutterShapeError naming the first field that breaks the spec."""
        arrays = {
            "points": self.points,
            "instance": self.instance,
            "category": self.category,
            "instance_category": self.instance_category,
            "instance_score": self.instance_score,
        }
        for name, array in arrays.items():
            if not isinstance(array, np.ndarray):
                raise ClutterShapeError(f"{where}: {name} must be an array")
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ClutterShapeError(f"{where}: points must be (n, 3), got {self.points.shape}")
        if not np.all(np.isfinite(self.points)):
            raise ClutterShapeError(f"{where}: points must be finite")
        for name in ("instance", "category", "instance_category"):
            if not np.issubdtype(arrays[name].dtype, np.integer):
                raise ClutterShapeError(f"{where}: {name} must hold integers, got {arrays[name].dtype}")
        if self.instance_category.ndim != 1 or self.instance_score.ndim != 1:
            raise ClutterShapeError(f"{where}: instance_category and instance_score must be 1-D")
        n, m = len(self.points), len(self.instance_category)
        if self.instance.shape != (n,) or self.category.shape != (n,):
            raise ClutterShapeError(f"{where}: instance and category need one value per point")
        if self.instance_score.shape != (m,):
            raise ClutterShapeError(f"{where}: instance_score needs one value per instance")
        if m and not (
            np.all(np.isfinite(self.instance_score)) and np.all((self.instance_score >= 0) & (self.instance_score <= 1))
        ):
            raise ClutterShapeError(f"{where}: instance_score must lie in 0..1")
        if n and (self.instance.min() < -1 or self.instance.max() >= m):
            raise ClutterShapeError(f"{where}: instance indices must lie in -1..{m - 1}")
        if (
            num_categories is not None
            and m
            and (self.instance_category.min() < 0 or self.instance_category.max() >= num_categories)
        ):
            raise ClutterShapeError(f"{where}: instance_category must lie in 0..{num_categories - 1}")


def save_segmentation(pred_dir: Path, segmentation: Segmentation) -> Path:
    """Write ``pred_dir/segmentation.npz`` atomically."""
    segmentation.validate(str(pred_dir))
    pred_dir.mkdir(parents=True, exist_ok=True)
    path = pred_dir / SEGMENTATION
    save_npz(
        path,
        {
            "points": segmentation.points.astype(np.float32),
            "instance": segmentation.instance.astype(np.int32),
            "category": segmentation.category.astype(np.int32),
            "instance_category": segmentation.instance_category.astype(np.int32),
            "instance_score": segmentation.instance_score.astype(np.float32),
        },
    )
    return path


def load_segmentation(pred_dir: Path, num_categories: int | None = None) -> Segmentation:
    """Read and check ``pred_dir/segmentation.npz`` (category ids too, given ``num_categories``)."""
    path = Path(pred_dir) / SEGMENTATION
    data = load_npz(path)
    missing = [k for k in ("points", "instance", "category", "instance_category", "instance_score") if k not in data]
    if missing:
        raise ClutterShapeError(f"{path}: missing {', '.join(missing)}")
    points = data["points"]
    raw = Segmentation(
        points=points.reshape(0, 3) if points.size == 0 else points,
        instance=data["instance"],
        category=data["category"],
        instance_category=data["instance_category"],
        instance_score=data["instance_score"],
    )
    raw.validate(str(path), num_categories)
    return Segmentation(
        points=raw.points.astype(np.float32),
        instance=raw.instance.astype(np.int64),
        category=raw.category.astype(np.int64),
        instance_category=raw.instance_category.astype(np.int64),
        instance_score=raw.instance_score.astype(np.float64),
    )


VIEW_MASKS = "view_masks.npz"
"""Beyond the spec: the 2D instances of every view an image method found (``segment --method rgb``)."""


@dataclass(frozen=True, eq=False)
class ViewMaskSet:
    labels: np.ndarray
    """(K, h, w) int16: per view and pixel, the index of its mask in this set, -1 = none."""
    view: np.ndarray
    """(M,) int32 view of each mask."""
    category: np.ndarray
    """(M,) int32 category id of each mask."""
    score: np.ndarray
    """(M,) float32 in 0..1."""


def save_view_masks(pred_dir: Path, masks: ViewMaskSet) -> Path:
    """Write ``pred_dir/view_masks.npz`` atomically."""
    pred_dir.mkdir(parents=True, exist_ok=True)
    path = pred_dir / VIEW_MASKS
    save_npz(
        path,
        {
            "labels": masks.labels.astype(np.int16),
            "view": masks.view.astype(np.int32),
            "category": masks.category.astype(np.int32),
            "score": masks.score.astype(np.float32),
        },
    )
    return path


def load_view_masks(
    pred_dir: Path, image_shape: tuple[int, int, int] | None = None, num_categories: int | None = None
) -> ViewMaskSet:
    """``pred_dir/view_masks.npz``, checked against the spec (section 2): labels (K, h, w)
    of ``image_shape`` (the scene's view count and image size, when given), one view,
    category and score per mask, every mask index in range and drawn in its own view only,
    categories below ``num_categories``. A file that breaks any of it is refused in one line."""
    path = Path(pred_dir) / VIEW_MASKS
    data = load_npz(path)
    missing = [k for k in ("labels", "view", "category", "score") if k not in data]
    if missing:
        raise ClutterShapeError(f"{path}: missing {', '.join(missing)}")
    masks = ViewMaskSet(data["labels"], data["view"], data["category"], data["score"])
    m = len(masks.category)
    arrays = (masks.labels, masks.view, masks.category)
    if any(a.dtype.kind not in "iu" for a in arrays) or masks.score.dtype.kind not in "fiu":
        raise ClutterShapeError(f"{path}: labels, view and category must be integers, score numbers")
    if masks.labels.ndim != 3 or masks.view.shape != (m,) or masks.score.shape != (m,) or masks.category.ndim != 1:
        raise ClutterShapeError(f"{path}: labels must be (K, h, w) and view, category, score one value per mask")
    if image_shape is not None and masks.labels.shape != tuple(image_shape):
        k, h, w = image_shape
        raise ClutterShapeError(
            f"{path}: labels are {masks.labels.shape[0]} view(s) of {masks.labels.shape[2]}x{masks.labels.shape[1]}, "
            f"the scene has {k} of {w}x{h}: the masks of another scene?"
        )
    if masks.labels.size and (masks.labels.min() < -1 or masks.labels.max() >= m):
        raise ClutterShapeError(f"{path}: labels must be -1 or a mask index below {m}, got {masks.labels.max()}")
    if m and (masks.view.min() < 0 or masks.view.max() >= masks.labels.shape[0]):
        raise ClutterShapeError(f"{path}: a mask's view is out of range (0..{masks.labels.shape[0] - 1})")
    if num_categories is not None and m and (masks.category.min() < 0 or masks.category.max() >= num_categories):
        raise ClutterShapeError(f"{path}: a mask's category is out of range (0..{num_categories - 1})")
    if m and not np.all(np.isfinite(masks.score)):
        raise ClutterShapeError(f"{path}: a mask's score is not a number")
    for k, labels in enumerate(masks.labels):
        drawn = np.unique(labels[labels >= 0])
        if np.any(masks.view[drawn] != k):
            raise ClutterShapeError(f"{path}: view {k} draws mask {drawn[masks.view[drawn] != k][0]} of another view")
    return masks
