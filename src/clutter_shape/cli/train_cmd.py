"""``clutter-shape train segmentation``: train a segmentation model."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from clutter_shape.errors import ClutterShapeError
from clutter_shape.segmentation.config import TrainConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "train",
        help="train a model on a simulated dataset",
        description="Train on DATASET/train, validate (mAP) on DATASET/val after every epoch, write MODEL. "
        "A checkpoint beside MODEL is written every epoch; rerunning the same command resumes from it.",
    )
    parser.add_argument("task", choices=("segmentation",), help="what to train")
    parser.add_argument("dataset", type=Path, help="dataset folder with train and val splits")
    parser.add_argument(
        "--method", choices=("point",), default="point", help="segmentation method (point, the only one so far)"
    )
    parser.add_argument("--out", type=Path, required=True, help="model file to write (.pt)")
    defaults = TrainConfig()
    parser.add_argument("--epochs", type=int, default=defaults.epochs, help=f"default {defaults.epochs}")
    parser.add_argument("--scenes", type=int, default=defaults.max_train_scenes, help="training scenes used at most")
    parser.add_argument("--val-scenes", type=int, default=defaults.val_scenes, help="validation scenes scored")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--device", default=defaults.device, help="cpu (default), cuda, cuda:1, ...")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from clutter_shape.segmentation.train import train_point_segmentation

    for name in ("epochs", "scenes", "val_scenes"):
        if getattr(args, name) < 1:
            raise ClutterShapeError(f"--{name.replace('_', '-')} must be at least 1")
    if not args.dataset.is_dir():
        raise ClutterShapeError(f"dataset folder not found: {args.dataset}")
    config = replace(
        TrainConfig(),
        epochs=args.epochs,
        max_train_scenes=args.scenes,
        val_scenes=args.val_scenes,
        seed=args.seed,
        device=args.device,
    )
    training = train_point_segmentation(args.dataset, args.out, config, progress=not args.quiet)
    final = training["final_val"]
    print(
        f"{args.out}: {training['train_scenes']} scenes, {len(training['history'])} epochs in "
        f"{training['seconds'] / 60:.1f} min; val mAP {100 * final['mAP']:.1f}, AP50 {100 * final['AP50']:.1f}"
    )
    return 0
