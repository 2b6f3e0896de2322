"""``clutter-shape segment``: instance segmentation of a scene's fused cloud."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.predictions import SEGMENTATION, Segmentation, save_segmentation, save_view_masks
from clutter_shape.dataset.reader import SceneData, is_scene, load_scene, scene_dirs
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "segment",
        help="instance segmentation of the fused cloud (writes segmentation.npz)",
        description="Segment SCENE into PRED/segmentation.npz. Given a split folder, segment every scene into "
        "PRED/<scene>/, skipping scenes already done.",
    )
    parser.add_argument("scene", type=Path, help="scene folder, or a split folder of scenes")
    parser.add_argument(
        "--method",
        choices=("point", "rgb", "fused"),
        required=True,
        help="point: the point-cloud network; rgb: per-view 2D masks projected and merged; fused: the same with "
        "the point network's features and a learned pixel affinity fused into the 2D network (the paper's method)",
    )
    parser.add_argument("--out", type=Path, required=True, help="prediction folder")
    parser.add_argument("--model", type=Path, help="model file (default: the shipped model of the method)")
    parser.add_argument(
        "--point-model",
        type=Path,
        help="fused: the point model whose per-point features the fused model takes (default: the shipped one; "
        "it must be the one the fused model was trained with)",
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--merge-categories",
        choices=("one", "any"),
        help="rgb: unite close partitions of one category only (the paper's equation) or of any, the union "
        "taking the category its masks' scores favour (default: the model's, tuned on validation)",
    )
    parser.add_argument(
        "--naming",
        choices=("classifier", "detector"),
        help="rgb: name each mask by the model's mask classifier (the default where the model has one) or by "
        "the detector's centre heatmap alone (the paper's way)",
    )
    parser.add_argument(
        "--refiner-weight",
        type=float,
        metavar="W",
        help="fused: weight of the point model's refiner in each merged instance's name and score, 0..1 (0: the "
        "masks' votes alone, the paper's naming; default: fused.naming.RefinerNaming's, chosen on validation)",
    )
    parser.add_argument(
        "--semantic-weight",
        type=float,
        help="point: weight of the backbone's per-point scores against the refiner's in each instance's "
        "category, 0..1 (default: the model's, tuned on validation)",
    )
    parser.add_argument(
        "--scales",
        metavar="LINK/SHIFT,...",
        help="point: the grouping's link radius and shift tolerance in mm, e.g. 5/10 or 5/10,4/20,5/7.5 (the first "
        "pair, then more scales whose proposals join it; default: the model's, tuned on validation)",
    )
    parser.add_argument(
        "--refiner-views",
        type=int,
        metavar="N",
        help="point: score each proposal in N turned views and average them, 1..64 (default: the model's, tuned "
        "on validation)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def _scales(text: str) -> tuple[tuple[float, float], ...]:
    """``5/10,4/20`` -> ((0.005, 0.01), (0.004, 0.02)): (link radius, shift tolerance) pairs in metres."""
    try:
        pairs = tuple(tuple(float(v) / 1000 for v in pair.split("/", 1)) for pair in text.split(","))
    except ValueError:
        pairs = ()
    if not pairs or any(len(pair) != 2 or not all(math.isfinite(v) and v > 0 for v in pair) for pair in pairs):
        raise ClutterShapeError(f"--scales: expected LINK/SHIFT pairs in mm, such as 5/10,4/20, not {text!r}")
    if len(set(pairs)) < len(pairs):
        raise ClutterShapeError(f"--scales: {text!r} names a pair twice")
    return pairs


def _segmenter(
    args: argparse.Namespace, scales: tuple[tuple[float, float], ...] | None
) -> Callable[[SceneData, FusedCloud, Path], Segmentation]:
    """The method's segmentation of a scene and its fused cloud; an image method also writes
    its per-view masks into the prediction folder. ``scales``: ``--scales``, parsed."""
    if args.method in ("rgb", "fused"):
        from clutter_shape.segmentation.rgb.detect import mask_set
        from clutter_shape.segmentation.rgb.predict import RGBSegmenter

        if args.method == "fused":
            from clutter_shape.segmentation.fused.naming import RefinerNaming
            from clutter_shape.segmentation.fused.predict import FusedSegmenter

            refiner = RefinerNaming() if args.refiner_weight is None else RefinerNaming(args.refiner_weight)
            rgb = FusedSegmenter(
                args.model,
                args.device,
                naming=args.naming != "detector",
                point_model=args.point_model,
                refiner=refiner,
            )
        else:
            rgb = RGBSegmenter(args.model, args.device, naming=args.naming != "detector")
        if args.naming == "classifier" and not rgb.naming:
            raise ClutterShapeError(
                f"--naming classifier: the model {args.model or 'shipped'} has no mask classifier (train one with "
                "clutter-shape train segmentation DATASET --method rgb)"
            )
        if args.merge_categories is not None:
            rgb = rgb.with_merge(across_categories=args.merge_categories == "any")

        def segment_rgb(scene: SceneData, cloud: FusedCloud, pred_dir: Path) -> Segmentation:
            masks = rgb.view_masks(scene, cloud)
            segmentation = rgb.segment(scene, cloud.points, masks)
            save_view_masks(pred_dir, mask_set(masks))
            return segmentation

        return segment_rgb
    from clutter_shape.segmentation.predict import PointSegmenter

    point = PointSegmenter(args.model, args.device)
    if args.semantic_weight is not None:
        point = point.with_grouping(semantic_weight=args.semantic_weight)
    if args.refiner_views is not None:
        point = point.with_grouping(refiner_views=args.refiner_views)
    if scales is not None:
        (link, shift), *more = scales
        point = point.with_grouping(link_radius=link, shift_tolerance=shift, more_scales=tuple(more))
    return lambda scene, cloud, pred_dir: point.segment(cloud)


def run(args: argparse.Namespace) -> int:
    for given, flag in ((args.merge_categories, "--merge-categories"), (args.naming, "--naming")):
        if given is not None and args.method == "point":
            raise ClutterShapeError(f"{flag} belongs to --method rgb or fused")
    for given, flag in ((args.point_model, "--point-model"), (args.refiner_weight, "--refiner-weight")):
        if given is not None and args.method != "fused":
            raise ClutterShapeError(f"{flag} belongs to --method fused")
    if args.refiner_weight is not None and not 0.0 <= args.refiner_weight <= 1.0:  # nan too
        raise ClutterShapeError(f"--refiner-weight must lie in 0..1, not {args.refiner_weight}")
    point_options = (
        (args.semantic_weight, "--semantic-weight"),
        (args.scales, "--scales"),
        (args.refiner_views, "--refiner-views"),
    )
    for given, flag in point_options:
        if given is not None and args.method != "point":
            raise ClutterShapeError(f"{flag} belongs to --method point")
    if args.refiner_views is not None and not 1 <= args.refiner_views <= 64:
        raise ClutterShapeError(f"--refiner-views must lie in 1..64, not {args.refiner_views}")
    scales = None if args.scales is None else _scales(args.scales)  # checked before anything is written
    if args.semantic_weight is not None and not 0.0 <= args.semantic_weight <= 1.0:
        raise ClutterShapeError(f"--semantic-weight must lie in 0..1, not {args.semantic_weight:g}")
    if is_scene(args.scene):
        jobs = [(args.scene, args.out)]
    elif args.scene.is_dir():
        jobs = [(s, args.out / s.name) for s in scene_dirs(args.scene)]
        if not jobs:
            raise ClutterShapeError(f"{args.scene} holds no scenes")
        jobs = [(s, p) for s, p in jobs if not (p / SEGMENTATION).is_file()]
    else:
        raise ClutterShapeError(f"scene folder not found: {args.scene}")
    segment = _segmenter(args, scales)
    for scene_dir, pred_dir in tqdm(jobs, desc="segment", unit="scene", disable=args.quiet or len(jobs) < 2):
        scene = load_scene(scene_dir)
        segmentation = segment(scene, fuse_scene(scene, with_labels=False), pred_dir)
        save_segmentation(pred_dir, segmentation)
        if len(jobs) == 1:
            found = len(segmentation.instance_category)
            print(f"{pred_dir / SEGMENTATION}: {found} instances, {len(segmentation.points)} points")
    if len(jobs) != 1:
        print(f"{args.out}: {len(jobs)} scene(s) segmented")
    return 0
