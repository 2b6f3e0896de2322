"""``clutter-shape segment``: instance segmentation of a scene's fused cloud."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from clutter_shape.dataset import layout
from clutter_shape.dataset.predictions import SEGMENTATION, save_segmentation
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import fuse_scene


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "segment",
        help="instance segmentation of the fused cloud (writes segmentation.npz)",
        description="Segment SCENE into PRED/segmentation.npz. Given a split folder, segment every scene into "
        "PRED/<scene>/, skipping scenes already done.",
    )
    parser.add_argument("scene", type=Path, help="scene folder, or a split folder of scenes")
    parser.add_argument("--method", choices=("point",), required=True, help="segmentation method")
    parser.add_argument("--out", type=Path, required=True, help="prediction folder")
    parser.add_argument("--model", type=Path, help="model file (default: the shipped model of the method)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from clutter_shape.segmentation.predict import PointSegmenter

    if (args.scene / layout.SCENE_CAMERA).is_file():
        jobs = [(args.scene, args.out)]
    elif args.scene.is_dir():
        jobs = [(s, args.out / s.name) for s in scene_dirs(args.scene)]
        if not jobs:
            raise ClutterShapeError(f"{args.scene} holds no scenes")
        jobs = [(s, p) for s, p in jobs if not (p / SEGMENTATION).is_file()]
    else:
        raise ClutterShapeError(f"scene folder not found: {args.scene}")
    segmenter = PointSegmenter(args.model, args.device)
    for scene_dir, pred_dir in tqdm(jobs, desc="segment", unit="scene", disable=args.quiet or len(jobs) < 2):
        scene = load_scene(scene_dir)
        segmentation = segmenter.segment(fuse_scene(scene, with_labels=False))
        save_segmentation(pred_dir, segmentation)
        if len(jobs) == 1:
            found = len(segmentation.instance_category)
            print(f"{pred_dir / SEGMENTATION}: {found} instances, {len(segmentation.points)} points")
    if len(jobs) != 1:
        print(f"{args.out}: {len(jobs)} scene(s) segmented")
    return 0
