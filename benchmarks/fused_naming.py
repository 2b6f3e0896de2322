"""How the fused method's instances are best named: the refiner's weight ``w``
(``fused.naming.RefinerNaming``) on validation scenes.

    python benchmarks/fused_naming.py data/val data_ideal/val data_unseen/val [--model FILE]
        [--weights 0 0.5 1] [--views 1 8]

Each scene is segmented once (the fused network, projection and merging); every weight then
(and refiner view count) renames and rescores the same instances (``fused.naming.refine_instances``), and the spec's
segmentation AP is printed per split, with the mean over the splits. Use validation splits
only: the default weight was chosen this way (docs/fusion.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.cloud import load_sample
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.evaluation.segmentation_ap import SceneInstances, category_blind, segmentation_ap
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.fused.naming import RefinerNaming
from clutter_shape.segmentation.fused.predict import FusedSegmenter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("splits", type=Path, nargs="+", help="validation splits")
    parser.add_argument("--model", type=Path, help="a fused model (default: the shipped one)")
    parser.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    parser.add_argument(
        "--views", type=int, nargs="+", default=[None], help="refiner views (default: the point model's count)"
    )
    args = parser.parse_args()
    segmenter = FusedSegmenter(args.model)
    fusion = FusionConfig()
    namings = [RefinerNaming(w, v) for w in args.weights for v in args.views]
    table: dict[RefinerNaming, list[float]] = {n: [] for n in namings}
    blind: dict[RefinerNaming, list[float]] = {n: [] for n in namings}
    for split in args.splits:
        merged = []
        for scene_dir in tqdm(scene_dirs(split), desc=f"segment {split}", unit="scene"):
            scene, sample = load_scene(scene_dir), load_sample(scene_dir, fusion)
            found = segmenter.merged(scene, sample.points, segmenter.view_masks(scene, sample))
            merged.append((scene, sample, found))
        for naming in namings:
            scenes = []
            for scene, sample, found in merged:
                named = segmenter.refine(scene, found, naming)
                scenes.append(
                    SceneInstances(
                        sample.instance,
                        sample.instance_category,
                        named.instance,
                        named.instance_category,
                        named.instance_score,
                    )
                )
            table[naming].append(100 * segmentation_ap(scenes, CATEGORY_NAMES).mAP)
            blind[naming].append(100 * segmentation_ap([category_blind(s) for s in scenes], ("any",)).mAP)
    print("| w | views | " + " | ".join(str(s) for s in args.splits) + " | mean |")
    print("|---" * (len(args.splits) + 3) + "|")
    for naming in namings:
        cells = " | ".join(f"{a:.2f} ({b:.2f})" for a, b in zip(table[naming], blind[naming], strict=True))
        views = "model's" if naming.views is None else naming.views
        print(f"| {naming.weight:g} | {views} | {cells} | {np.mean(table[naming]):.2f} |")
    print("mAP (category-blind mAP in brackets)")


if __name__ == "__main__":
    main()
