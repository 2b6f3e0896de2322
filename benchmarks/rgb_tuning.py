"""Time of the RGB branch's merge tuning (``rgb.train.tune_merging``), as ``train segmentation
--method rgb`` runs it after the 2D network and the mask classifier.

    python benchmarks/rgb_tuning.py data/val data_ideal/val [--model FILE] [--scenes 10] [--per-h]

The tuning sets are the first ``--scenes`` scenes of each split (``train``'s ``val_scenes``).
The tuning merges each scene once per erosion and category rule up to the largest h and
reads every smaller h's instances off that pass (``merge.merge_partitions_at``); this prints
its time and choice. ``--per-h`` also merges every setting on its own, as the tuning did
before, and prints that time and whether every setting's mAP and AP50 agree.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.segmentation.rgb import train as rgb_train
from clutter_shape.segmentation.rgb.merge import merge_partitions
from clutter_shape.segmentation.rgb.model_io import SHIPPED_RGB_MODEL
from clutter_shape.segmentation.rgb.predict import RGBSegmenter
from clutter_shape.training.engine import deterministic


def per_h(cloud, parts, thresholds, across, samples):
    """``merge_partitions_at`` the way the tuning merged before: every h on its own."""
    return [merge_partitions(cloud, parts, h, across, samples) for h in thresholds]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("splits", type=Path, nargs="+", help="validation splits, e.g. data/val data_ideal/val")
    parser.add_argument("--model", type=Path, default=SHIPPED_RGB_MODEL)
    parser.add_argument("--scenes", type=int, default=10, help="first scenes of each split (train's val_scenes)")
    parser.add_argument("--per-h", action="store_true", help="also merge every h on its own and compare")
    args = parser.parse_args()
    segmenter = RGBSegmenter(args.model)
    sets = [scene_dirs(split)[: args.scenes] for split in args.splits]
    timings, tables = {}, {}
    passes = [("one pass", rgb_train.merge_partitions_at)] + ([("per h", per_h)] if args.per_h else [])
    for name, merging in passes:
        rgb_train.merge_partitions_at = merging
        began = time.perf_counter()
        with deterministic():
            best, tables[name] = rgb_train.tune_merging(segmenter, sets, lambda text: None)
        timings[name] = time.perf_counter() - began
        print(f"{name}: {timings[name]:.1f} s for {len(tables[name])} settings on {sum(map(len, sets))} scenes")
        print(
            f"  chose erosion {best['erosion']}, across categories {best['across_categories']}, "
            f"h {best['chamfer_threshold']:g}"
        )
    if args.per_h:
        same = all(
            (tables["one pass"][k]["mAP"], tables["one pass"][k]["AP50"]) == (row["mAP"], row["AP50"])
            for k, row in tables["per h"].items()
        )
        print(
            f"every setting's mAP and AP50 the same: {same}; one pass takes "
            f"{timings['one pass'] / timings['per h']:.2f}x the time"
        )


if __name__ == "__main__":
    main()
