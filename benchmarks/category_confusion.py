"""Which categories a segmentation gives the objects it cuts out well.

    clutter-shape segment data_unseen/val --method rgb --out pred/rgb/val
    python benchmarks/category_confusion.py data_unseen/val pred/rgb

Each ground-truth instance of at least 50 cloud points (the spec's scoring size) is matched,
whatever its category, to the predicted instance of highest point IoU; at IoU >= 0.5 it
counts as found, and the found ones are tallied by the category they were given. Category-blind
mAP far above the per-category figure says that objects are cut out and misnamed; this says
which names they get.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from clutter_shape.evaluation.segmentation_ap import SegmentationAPConfig, prepare_scene
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs, scene_instances
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES

MIN_POINTS, FOUND_IOU = SegmentationAPConfig().min_gt_points, 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="DATASET/SPLIT folder")
    parser.add_argument("pred", type=Path, help="prediction root of one method (as evaluate --pred takes it)")
    args = parser.parse_args()
    named: Counter[tuple[str, str]] = Counter()
    total: Counter[str] = Counter()
    for scene_dir, pred_dir in find_prediction_dirs(args.split, args.pred):
        prepared = prepare_scene(scene_instances(scene_dir, pred_dir, FusionConfig()))
        for k, category in enumerate(prepared.gt_cat):
            if prepared.gt_size[k] < MIN_POINTS:
                continue
            truth = CATEGORY_NAMES[category]
            total[truth] += 1
            if len(prepared.iou) and prepared.iou[:, k].max() >= FOUND_IOU:
                given = prepared.scene.pred_category[int(prepared.iou[:, k].argmax())]
                named[(truth, CATEGORY_NAMES[given])] += 1
    print(f"{'category':10s} {'objects':>7s} {'found':>5s} {'named right':>11s}  named wrong (count)")
    for category in CATEGORY_NAMES:
        if not total[category]:
            continue
        found = sum(n for (truth, _), n in named.items() if truth == category)
        wrong = sorted(((n, name) for (truth, name), n in named.items() if truth == category != name), reverse=True)
        print(
            f"{category:10s} {total[category]:7d} {found:5d} {named[(category, category)]:11d}  "
            + ", ".join(f"{name} {n}" for n, name in wrong)
        )


if __name__ == "__main__":
    main()
