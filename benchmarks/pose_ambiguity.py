"""How much of a split's labelled poses the geometry can tell at all: per category, the share
of instances whose complete true shape looks the same under a rotation the metric calls
wrong, and the labelling conventions that no shape decides.

    python benchmarks/pose_ambiguity.py data/val [--scenes 20] [--wrong-deg 30] [--rotations 500]

Read from the truth files alone (``scene_objects.json``, ``gt_shapes.npz``):

- ``self-similar``: the complete deformed surface (512 of its points against all of
  ``gt_shapes.npz``'s, canonical frame) turned by the rotation that moves it least among the
  rotations more than ``--wrong-deg`` degrees wrong (the spec's symmetric error: the 24 turns
  of the cube and ``--rotations`` random ones, then a local refinement of the best) lies within ``--within`` mm^2 (mean
  squared chamfer distance, both ways) of itself. Such an instance's label cannot be found
  even from its whole surface, let alone from five partial views: a pear is nearly a solid
  of revolution about its long axis, a fruit nearly a ball. The column beside it is the
  median of that distance (mm^2); Table I's known-pose shapes are within about 16 mm^2.
- ``order broken``: instances whose deformed extents break the orderings of their
  category's frame rule (``objects.canonical.frame_rules_hold``: a box's x >= y >= z, ...);
  frames version 1 had them (x the longest extent before the deformation, a box's z its
  scan's up), version 2 draws only deformations that keep them, so this column is 0 there.

It explained the gap between issue 12's 90% bar and what the version-1 labels allowed, and
checks that version-2 labels leave only what each group forgives (docs/pose.md).
Analysis, not a choice: no default depends on it.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.objects.canonical import frame_rules_hold
from clutter_shape.objects.symmetry import SymmetryGroup

MM2 = 1e6


def turned_distance_mm2(points: np.ndarray, surface: cKDTree, rotation: np.ndarray) -> float:
    """Mean squared chamfer distance (mm^2) between a surface and itself turned by
    ``rotation``: ``points`` (n, 3) sampled on it, turned both ways, against all of its
    points (``surface``); a rotation is an isometry, so the two one-sided terms are these."""
    forward, backward = surface.query(points @ rotation.T)[0], surface.query(points @ rotation)[0]
    return float(MM2 * (np.mean(forward**2) + np.mean(backward**2)) / 2)


def closest_wrong_rotation(
    points: np.ndarray, surface: cKDTree, group: SymmetryGroup, wrong_deg: float, count: int, rng: np.random.Generator
) -> float:
    """The smallest chamfer distance (mm^2) between ``points`` and the same points turned
    by a rotation more than ``wrong_deg`` degrees from the identity under the instance's
    symmetry group: coarse candidates, then a local search around the best."""
    candidates = np.concatenate([Rotation.create_group("O").as_matrix(), Rotation.random(count, rng).as_matrix()])
    best, best_rotation = np.inf, None
    for _round in range(3):
        identity = np.eye(3)[None].repeat(len(candidates), 0)
        wrong = candidates[group.rotation_error(candidates, identity) > wrong_deg]
        for rotation in wrong:
            distance = turned_distance_mm2(points, surface, rotation)
            if distance < best:
                best, best_rotation = distance, rotation
        if best_rotation is None:
            break
        turns = Rotation.from_rotvec(rng.normal(scale=np.radians(5.0 / (_round + 1)), size=(64, 3))).as_matrix()
        candidates = turns @ best_rotation
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path)
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--wrong-deg", type=float, default=30.0)
    parser.add_argument("--rotations", type=int, default=500)
    parser.add_argument("--within", type=float, default=4.0, help="mm^2 (about 2 mm RMS, a depth sensor's noise)")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    records: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for scene_dir in scene_dirs(args.split)[: args.scenes]:
        scene = load_scene(scene_dir)
        shapes = scene.gt_shapes
        for inst in scene.objects:
            surface = shapes[inst.inst_id].astype(np.float64)
            points = surface[rng.choice(len(surface), size=min(512, len(surface)), replace=False)]
            record = records[inst.category]
            distance = closest_wrong_rotation(points, cKDTree(surface), inst.group, args.wrong_deg, args.rotations, rng)
            record["distance"].append(distance)
            record["order broken"].append(float(not frame_rules_hold(inst.category, np.asarray(inst.extent))))

    print(
        f"{args.split}: % of instances; wrong = more than {args.wrong_deg:g} deg; "
        f"self-similar within {args.within:g} mm^2"
    )
    print("| category | n | self-similar | median mm^2 | order broken |")
    print("|---|---|---|---|---|")
    every: list[float] = []
    for name in sorted(records):
        record = records[name]
        distance = np.array(record["distance"])
        every += list(distance)

        def share(key: str, record: dict[str, list[float]] = record) -> str:
            return f"{100 * np.mean(record[key]):.1f}" if record.get(key) else "-"

        print(
            f"| {name} | {len(distance)} | {100 * np.mean(distance <= args.within):.1f} | {np.median(distance):.2f} "
            f"| {share('order broken')} |"
        )
    print(f"| all | {len(every)} | {100 * np.mean(np.array(every) <= args.within):.1f} | {np.median(every):.2f} | |")


if __name__ == "__main__":
    main()
