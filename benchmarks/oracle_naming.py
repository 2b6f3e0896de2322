"""How far naming alone could take a segmentation: its mAP as it is, with every instance
given the category of the ground-truth object it overlaps most (its scores kept), and
category-blind.

    python benchmarks/oracle_naming.py data_test/test pred/fused/test

An analysis of predictions already scored, not a way to choose anything: the "named by the
truth" figure bounds what a better namer could reach with the same masks and scores.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from clutter_shape.evaluation.segmentation_ap import category_blind, segmentation_ap
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs, scene_instances
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="a split with ground truth")
    parser.add_argument("pred", type=Path, help="its segmentation predictions (PRED/<scene>)")
    args = parser.parse_args()
    fusion = FusionConfig()
    plain, named = [], []
    for scene_dir, pred_dir in find_prediction_dirs(args.split, args.pred):
        scene = scene_instances(scene_dir, pred_dir, fusion)
        category = scene.pred_category.copy()
        for k in range(len(category)):
            covered = scene.gt_instance[(scene.pred_instance == k) & (scene.gt_instance >= 0)]
            if len(covered):
                category[k] = scene.gt_category[np.bincount(covered).argmax()]
        plain.append(scene)
        named.append(replace(scene, pred_category=category))
    print(f"{args.pred} on {args.split} (mAP, %)")
    print(f"as predicted: {100 * segmentation_ap(plain, CATEGORY_NAMES).mAP:.2f}")
    print(f"named by the truth: {100 * segmentation_ap(named, CATEGORY_NAMES).mAP:.2f}")
    print(f"category-blind: {100 * segmentation_ap([category_blind(s) for s in plain], ('any',)).mAP:.2f}")


if __name__ == "__main__":
    main()
