"""Time and peak memory of `clutter-shape segment --method point` per scene.

    python benchmarks/segment.py data/test_hard [--model FILE] [--scenes 10] [--device cpu]

Each scene is read from disk, fused (5 views, 4 mm voxels), run through the network and
grouped, exactly as the command does; the first scene warms up and is not counted.
Targets (issue 3, 15-object scene, 2-core CPU): <= 1.5 s and <= 3 GB.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np

from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.geometry.pointcloud import fuse_scene
from clutter_shape.segmentation.predict import PointSegmenter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="split folder, e.g. data/test_hard")
    parser.add_argument("--model", type=Path, help="default: the shipped model")
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    segmenter = PointSegmenter(args.model, args.device)
    dirs = scene_dirs(args.split)[: args.scenes + 1]
    if len(dirs) < 2:
        raise SystemExit(f"{args.split}: need at least 2 scenes (the first one only warms up)")
    rows = []
    for index, scene_dir in enumerate(dirs):
        start = time.perf_counter()
        scene = load_scene(scene_dir)
        cloud = fuse_scene(scene, with_labels=False)
        fused = time.perf_counter()
        outputs = segmenter.outputs(cloud.points, cloud.colors)
        networked = time.perf_counter()
        found = segmenter.instances(cloud.points, outputs)
        done = time.perf_counter()
        if index > 0:
            rows.append(
                (done - start, fused - start, networked - fused, done - networked, len(cloud), len(found.score))
            )
    total, fusion, network, grouping, points, instances = (np.array(c) for c in zip(*rows, strict=True))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(
        f"{len(rows)} scenes of {args.split} ({points.mean():.0f} points, {instances.mean():.1f} instances on average)"
    )
    print(f"per scene: {total.mean():.2f} s mean, {total.max():.2f} s max")
    print(f"  read + fuse {fusion.mean():.2f} s | network {network.mean():.2f} s | grouping {grouping.mean():.2f} s")
    print(f"peak memory: {peak:.2f} GB")


if __name__ == "__main__":
    main()
