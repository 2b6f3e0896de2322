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

import numpy as np

from clutter_shape.evaluation.segmentation_ap import iou_matrix
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs, scene_instances
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES

MIN_POINTS, FOUND_IOU = 50, 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="DATASET/SPLIT folder")
    parser.add_argument("pred", type=Path, help="prediction root of one method (as evaluate --pred takes it)")
    args = parser.parse_args()
    named: Counter[tuple[str, str]] = Counter()
    total: Counter[str] = Counter()
    for scene_dir, pred_dir in find_prediction_dirs(args.split, args.pred):
        scene = scene_instances(scene_dir, pred_dir, FusionConfig())
        ids = sorted(scene.gt_category)
        gt = np.full(len(scene.gt_instance), -1, dtype=np.int64)
        for k, inst in enumerate(ids):
            gt[scene.gt_instance == inst] = k
        iou, size = iou_matrix(scene.pred_instance, gt, len(scene.pred_category), len(ids))
        for k, inst in enumerate(ids):
            if size[k] < MIN_POINTS:
                continue
            truth = CATEGORY_NAMES[scene.gt_category[inst]]
            total[truth] += 1
            if len(scene.pred_category) and iou[:, k].max() >= FOUND_IOU:
                named[(truth, CATEGORY_NAMES[scene.pred_category[int(iou[:, k].argmax())]])] += 1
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
