"""Time and peak memory of `clutter-shape segment --method point|rgb` per scene.

    python benchmarks/segment.py data/test_hard [--method point|rgb|fused] [--model FILE] [--scenes 10] [--device cpu]

Each scene is read from disk, fused (5 views, 4 mm voxels) and segmented exactly as the
command does: point runs the network and groups; rgb runs the 2D network on the five views,
projects the masks and merges the partitions; fused runs the point network on the cloud
first (its time counts in "network") and its refiner names the merged instances (counted
in "projection + merging"). The first scene warms up and is not counted.
Targets (15-object scene, 2-core CPU): point <= 1.5 s and <= 3 GB (issue 3); rgb <= 1.5 s (issue 5);
fused <= 1.6 s and <= 3 GB (issue 11).
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.segmentation.fused.predict import FusedSegmenter
from clutter_shape.segmentation.predict import PointSegmenter
from clutter_shape.segmentation.rgb.predict import RGBSegmenter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="split folder, e.g. data/test_hard")
    parser.add_argument("--method", choices=("point", "rgb", "fused"), default="point")
    parser.add_argument("--model", type=Path, help="default: the shipped model of the method")
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    rgb = RGBSegmenter(args.model, args.device) if args.method == "rgb" else None
    if args.method == "fused":
        rgb = FusedSegmenter(args.model, args.device)
    point = PointSegmenter(args.model, args.device) if args.method == "point" else None
    dirs = scene_dirs(args.split)[: args.scenes + 1]
    if len(dirs) < 2:
        raise SystemExit(f"{args.split}: need at least 2 scenes (the first one only warms up)")
    rows = []
    for index, scene_dir in enumerate(dirs):
        start = time.perf_counter()
        scene = load_scene(scene_dir)
        cloud = fuse_scene(scene, with_labels=False)
        fused = time.perf_counter()
        if point is not None:
            outputs = point.outputs(cloud.points, cloud.colors)
            networked = time.perf_counter()
            scores = point.instances(cloud.points, outputs).score
        else:
            masks = rgb.view_masks(scene, cloud)
            networked = time.perf_counter()
            scores = rgb.segment(scene, cloud.points, masks).instance_score
        done = time.perf_counter()
        if index > 0:
            rows.append((done - start, fused - start, networked - fused, done - networked, len(cloud), len(scores)))
    total, fusion, network, grouping, points, instances = (np.array(c) for c in zip(*rows, strict=True))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(
        f"--method {args.method}: {len(rows)} scenes of {args.split} "
        f"({points.mean():.0f} points, {instances.mean():.1f} instances on average)"
    )
    print(f"per scene: {total.mean():.2f} s mean, {total.max():.2f} s max")
    last = "grouping" if args.method == "point" else "projection + merging"
    print(f"  read + fuse {fusion.mean():.2f} s | network {network.mean():.2f} s | {last} {grouping.mean():.2f} s")
    print(f"peak memory: {peak:.2f} GB")


if __name__ == "__main__":
    main()
