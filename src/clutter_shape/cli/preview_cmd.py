"""``clutter-shape preview``: a picture of a scene's views and fused cloud, its predicted masks, or its shapes."""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.files import atomic_write
from clutter_shape.dataset.reader import load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.viz.preview import preview_image


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "preview",
        help="picture of a scene: its views and fused cloud, or its estimated shapes",
        description="Read SCENE (our layout or plain BOP), fuse its depth into one cloud and write a PNG "
        "with every view and the cloud coloured by ground-truth instance.",
    )
    parser.add_argument("scene", type=Path, help="scene folder, e.g. data/test/000000")
    parser.add_argument("--out", type=Path, required=True, help="PNG file to write")
    parser.add_argument("--tile-width", type=int, default=400, help="width of each tile in pixels (default 400)")
    parser.add_argument(
        "--pred",
        type=Path,
        help="prediction folder with objects.json: draw the observed cloud, estimated and true shapes instead",
    )
    parser.add_argument(
        "--masks",
        type=Path,
        help="prediction folder of segment --method rgb (view_masks.npz, segmentation.npz): draw the masks "
        "over every view and the merged cloud by instance instead",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.tile_width < 32:
        raise ClutterShapeError(f"--tile-width must be at least 32, got {args.tile_width}")
    if args.out.suffix.lower() != ".png":
        raise ClutterShapeError(f"--out must name a .png file, got {args.out}")
    if args.out.is_dir():
        raise ClutterShapeError(f"--out {args.out} is a folder; name a .png file")
    if args.pred is not None and args.masks is not None:
        raise ClutterShapeError("--pred and --masks draw different pictures; give one")
    scene = load_scene(args.scene)
    if args.masks is not None:
        from clutter_shape.dataset.predictions import load_segmentation, load_view_masks
        from clutter_shape.objects.categories import CATEGORY_NAMES
        from clutter_shape.viz.preview import masks_image

        camera = scene.views[0].camera
        masks = load_view_masks(args.masks, (len(scene.views), camera.height, camera.width), len(CATEGORY_NAMES))
        image = masks_image(scene, masks, load_segmentation(args.masks, len(CATEGORY_NAMES)), args.tile_width)
        return _write(args, image, f"{len(scene.views)} views with {len(masks.category)} masks")
    cloud = fuse_scene(scene, with_labels=True)
    if args.pred is not None:
        from clutter_shape.dataset.shape_predictions import load_estimates
        from clutter_shape.viz.preview import shapes_image

        if scene.objects is None:
            raise ClutterShapeError(f"{args.scene}: --pred needs scene_objects.json for the true shapes")
        image = shapes_image(scene, cloud, load_estimates(args.pred), args.tile_width)
    else:
        image = preview_image(scene, cloud, args.tile_width)
    return _write(args, image, f"{len(scene.views)} views, fused cloud of {len(cloud)} points")


def _write(args: argparse.Namespace, image: Image.Image, summary: str) -> int:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(args.out) as handle:
        image.save(handle, format="PNG")
    print(f"{args.out}: {summary}")
    return 0
