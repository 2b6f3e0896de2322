"""Training and evaluation examples: an instance's observed points in its canonical frame
and its complete true shape.

The observed points are the instance's points of the fused cloud, taken from the
ground-truth masks: the partial view the estimator gets in a cluttered scene.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.geometry.transforms import invert_transform, transform_points
from clutter_shape.objects.symmetry import SymmetryGroup


@dataclass(frozen=True, eq=False)
class ShapeSample:
    scene: str
    inst_id: int
    category: str
    observed: np.ndarray
    """(n, 3) float32 observed points in the instance's canonical frame."""
    truth: np.ndarray
    """(P, 3) float32 points on the complete true surface, canonical frame."""
    T_world_obj: np.ndarray | None = None
    """(4, 4) the true pose: the observed points in the world are T_world_obj applied to
    ``observed`` (what the pose network learns to undo)."""
    group: SymmetryGroup | None = None
    """The instance's symmetry group (``InstanceGT.group``): what the pose loss forgives."""


def scene_shape_samples(
    scene_dir: Path, min_points: int, truth_points: int = 2048, fusion: FusionConfig | None = None
) -> list[ShapeSample]:
    """One sample per instance of a simulated scene with at least ``min_points`` observed points."""
    scene = load_scene(scene_dir)
    if scene.objects is None:
        raise ClutterShapeError(f"{scene_dir}: no scene_objects.json, so no true poses and shapes")
    cloud = fuse_scene(scene, fusion, with_labels=True)
    shapes = scene.gt_shapes
    samples = []
    for obj in scene.objects:
        mask = cloud.labels == obj.inst_id
        if int(mask.sum()) < min_points:
            continue
        observed = transform_points(invert_transform(obj.T_world_obj), cloud.points[mask]).astype(np.float32)
        truth = shapes[obj.inst_id]
        pick = np.random.default_rng(obj.inst_id).choice(len(truth), min(truth_points, len(truth)), replace=False)
        samples.append(
            ShapeSample(scene.name, obj.inst_id, obj.category, observed, truth[pick], obj.T_world_obj, obj.group)
        )
    return samples


def load_shape_samples(
    scene_dirs: list[Path], min_points: int, progress: bool = True, threads: int = 2
) -> list[ShapeSample]:
    """Samples of many scenes (image decoding runs outside the GIL, so threads help)."""
    with ThreadPoolExecutor(max_workers=threads) as pool:
        jobs = pool.map(lambda d: scene_shape_samples(d, min_points), scene_dirs)
        per_scene = list(tqdm(jobs, total=len(scene_dirs), desc="fuse", unit="scene", disable=not progress))
    return [sample for samples in per_scene for sample in samples]


def fixed_count(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` rows of ``points`` in random order (with repeats when there are fewer)."""
    return points[rng.choice(len(points), count, replace=len(points) < count)]
