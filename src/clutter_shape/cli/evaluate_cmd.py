"""``clutter-shape evaluate``: the paper's tables for predictions of one or more splits."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from clutter_shape.atomic_io import atomic_write
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.box_pr import evaluate_box_split
from clutter_shape.evaluation.mask_ap import evaluate_view_masks, has_view_masks
from clutter_shape.evaluation.pose_eval import evaluate_pose_split, has_estimated_poses
from clutter_shape.evaluation.provenance import split_provenance
from clutter_shape.evaluation.segmentation_eval import evaluate_segmentation_split
from clutter_shape.evaluation.shape_eval import evaluate_shape_split, has_estimates
from clutter_shape.evaluation.tables import (
    box_table,
    chamfer_table,
    clutter_level,
    pose_category_table,
    pose_table,
    segmentation_table,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "evaluate",
        help="score predictions: the paper's Table II (segmentation AP), Table I (chamfer distance), Table III "
        "(box precision and recall) and pose accuracy",
        description="Score the predictions under each --pred ROOT (one method each; scenes at "
        "ROOT/<split>/<scene> or, for one split, ROOT/<scene>) on the given splits. Prints Table II in "
        "Markdown, Tables I and III where the predictions hold shape estimates (objects.json), and the pose accuracy "
        "where those were placed with estimated poses; --json writes every figure.",
    )
    parser.add_argument("splits", type=Path, nargs="+", help="DATASET/SPLIT folders")
    parser.add_argument("--pred", type=Path, action="append", required=True, help="prediction root (repeatable)")
    parser.add_argument("--name", action="append", help="row name of each --pred (default: its folder name)")
    parser.add_argument(
        "--allow-seen",
        action="store_true",
        help="score splits whose dataset.json says they are not held out (simulated with the training instances, "
        "as validation splits are, or with a training split's seed); the tables and the JSON say so",
    )
    parser.add_argument("--json", type=Path, help="write all figures as JSON here")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    names = args.name or [p.name for p in args.pred]
    if len(names) != len(args.pred):
        raise ClutterShapeError("give one --name per --pred")
    for split in args.splits:
        if not split.is_dir():
            raise ClutterShapeError(f"split folder not found: {split}")
    seen = [p for p in map(split_provenance, args.splits) if not p.held_out]
    if seen and not args.allow_seen:
        raise ClutterShapeError(f"{seen[0].reason}: not a held-out split; pass --allow-seen to score it anyway")
    table: dict[str, dict[str, dict]] = {}
    chamfer: dict[str, dict[str, float]] = {}
    chamfer_counts: dict[str, dict[str, tuple[int, int]]] = {}
    views: dict[str, dict[str, dict]] = {}
    blind: dict[str, dict[str, dict]] = {}
    poses: dict[str, dict[str, dict]] = {}
    boxes: dict[str, dict[str, dict]] = {}
    details: dict[str, dict] = {"segmentation": {}, "shape": {}, "view_masks": {}, "pose": {}, "boxes": {}}
    details["seen"] = {p.split: p.reason for p in seen}
    for name, root in zip(names, args.pred, strict=True):
        if not root.is_dir():
            raise ClutterShapeError(f"prediction folder not found: {root}")
        for split in args.splits:
            result = evaluate_segmentation_split(split, root, progress=not args.quiet)
            column = clutter_level(split)
            if list(map(clutter_level, args.splits)).count(column) > 1:
                column = split.name  # two splits of one clutter level keep their own columns
            table.setdefault(name, {})[column] = {"mAP": result.mAP, "AP25": result.AP25, "AP50": result.AP50}
            if result.category_blind is not None:
                b = result.category_blind
                blind.setdefault(name, {})[column] = {"mAP": b.mAP, "AP25": b.AP25, "AP50": b.AP50}
            details["segmentation"].setdefault(name, {})[split.name] = {"column": column, **result.to_json()}
            if has_view_masks(split, root):
                masks = evaluate_view_masks(split, root, progress=not args.quiet)
                views.setdefault(name, {})[column] = {"mAP": masks.mAP, "AP25": masks.AP25, "AP50": masks.AP50}
                details["view_masks"].setdefault(name, {})[split.name] = {"column": column, **masks.to_json()}
            if has_estimates(root, split):
                shape = evaluate_shape_split(split, root, progress=not args.quiet)
                chamfer.setdefault(name, {})[column] = shape.mean
                chamfer_counts.setdefault(name, {})[column] = (shape.true_positives, shape.ground_truth)
                details["shape"].setdefault(name, {})[split.name] = {"column": column, **shape.to_json()}
                box = evaluate_box_split(split, root, progress=not args.quiet)[0.0]
                boxes.setdefault(name, {})[column] = box.overall
                details["boxes"].setdefault(name, {})[split.name] = {"column": column, **box.to_json()}
                if has_estimated_poses(root, split):
                    pose = evaluate_pose_split(split, root, progress=not args.quiet)
                    poses.setdefault(name, {})[column] = pose.to_json()
                    details["pose"].setdefault(name, {})[split.name] = {"column": column, **pose.to_json()}
    for provenance in seen:  # before every table, so no copy of them loses it
        print(f"NOT HELD OUT: {provenance.reason}; its figures are not held-out figures\n")
    print("Table II: instance segmentation of the fused cloud (%)\n")
    print(segmentation_table(table))
    if blind:
        print("\nThe same, category-blind: every instance of one category (%)\n")
        print(segmentation_table(blind))
    if views:
        print("\n2D instance masks of the views, COCO-style, for reference (%)\n")
        print(segmentation_table(views))
    if chamfer:
        print(
            "\nTable I: chamfer distance of the estimated shapes "
            "(mm^2, over the true positives at IoU >= 0.5; in brackets: true positives / ground truth)\n"
        )
        print(chamfer_table(chamfer, chamfer_counts))
    if boxes:
        print(
            "\nTable III: shape precision and recall at 3D box IoU (%; means over IoU 0.10..0.55, every predicted "
            "object against every seen ground-truth one)\n"
        )
        print(box_table(boxes))
    if poses:
        print(
            "\nPose accuracy of the estimated poses (% of the true positives within each threshold; "
            "in brackets: % of every ground-truth object, a missed one a miss)\n"
        )
        print(pose_table(poses))
        for metric in ("10deg5cm", "5deg2cm", "IoU75"):
            print(f"\nPose accuracy per category: % of each category's ground truth within {metric}\n")
            print(pose_category_table(poses, metric))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(args.json) as handle:
            handle.write((json.dumps(details, indent=1, sort_keys=True) + "\n").encode())
    return 0
