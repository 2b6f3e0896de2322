"""Time of fusing a scene and building its voxel hierarchy, with the voxel cells found by
packed integer keys (``geometry.voxels``, as the package does) and by
``np.unique(axis=0)`` (as it did before), and a check that both give the same arrays.

    python benchmarks/fusion.py data/train [--scenes 10]

Each scene's images are decoded once before the timing, so the figures are the fusion's
own work (back-projection, crop, voxel merge) and the point network's hierarchy (three
voxel poolings and four kNN graphs), one thread; training fuses every training, refiner
and validation scene once per run (630 for README's point command), inference one per scene.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.geometry import pointcloud, voxels
from clutter_shape.segmentation import hierarchy
from clutter_shape.segmentation.config import PointNetConfig


def rows_by_numpy(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``voxels.unique_rows`` as numpy's own row-wise unique computes it."""
    unique, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    return unique, inverse.reshape(-1), counts


def fused(scenes: list, unique) -> tuple[float, list[np.ndarray]]:
    """Mean seconds per scene of fusing and the hierarchy with ``unique`` as the row-wise
    unique, and the arrays made."""
    packed = voxels.unique_rows
    voxels.unique_rows = pointcloud.unique_rows = unique
    net = PointNetConfig()
    arrays, began = [], time.perf_counter()
    try:
        for scene in scenes:
            cloud = fuse_scene(scene, with_labels=True)
            levels = hierarchy.build_hierarchy(cloud.points, net.voxel_sizes, net.neighbours)
            arrays += [cloud.points, cloud.colors, cloud.labels, cloud.counts, *levels.parents, *levels.neighbours]
    finally:
        voxels.unique_rows = pointcloud.unique_rows = packed
    return (time.perf_counter() - began) / len(scenes), arrays


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="a split of scenes, e.g. data/train")
    parser.add_argument("--scenes", type=int, default=10)
    args = parser.parse_args()
    scenes = [load_scene(d) for d in scene_dirs(args.split)[: args.scenes]]
    for scene in scenes:  # decode the images once, outside the timing
        for view in scene.views:
            view.depth, view.rgb, view.labels  # noqa: B018
    packed_seconds, packed = fused(scenes, voxels.unique_rows)
    numpy_seconds, reference = fused(scenes, rows_by_numpy)
    same = all(np.array_equal(a, b) for a, b in zip(packed, reference, strict=True))
    print(f"{len(scenes)} scenes of {args.split}, fused and pooled into the point network's hierarchy")
    print(f"np.unique(axis=0)        {numpy_seconds:.3f} s per scene")
    print(f"packed keys (shipped)    {packed_seconds:.3f} s per scene")
    print(f"packed / numpy: {packed_seconds / numpy_seconds:.2f}x the time; the same arrays: {same}")


if __name__ == "__main__":
    main()
