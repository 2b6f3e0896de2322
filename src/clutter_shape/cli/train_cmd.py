"""``clutter-shape train segmentation|shape|pose|direct-pose``: train a segmentation, shape or pose
model, or the FS-Net-style baseline of Table III."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

from clutter_shape.errors import ClutterShapeError
from clutter_shape.pose.config import DIRECT_TRAIN, PoseTrainConfig
from clutter_shape.segmentation.config import TrainConfig
from clutter_shape.segmentation.fused.config import CONTEXTS, FusionConfig
from clutter_shape.segmentation.rgb.config import ImageTrainConfig
from clutter_shape.shape.config import ShapeTrainConfig

Config = TypeVar("Config", TrainConfig, ShapeTrainConfig, ImageTrainConfig, PoseTrainConfig)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "train",
        help="train a segmentation, shape or pose model (or the direct pose-and-size baseline) on a simulated dataset",
        description="Train on DATASET/train, validate on DATASET/val after every epoch (segmentation: mAP; "
        "shape: chamfer distance; pose, direct-pose: the share within 10 deg 5 cm), write MODEL. "
        "A checkpoint beside MODEL is written every epoch; rerunning the same command resumes from it.",
    )
    parser.add_argument(
        "task",
        choices=("segmentation", "shape", "pose", "direct-pose"),
        help="what to train (direct-pose: the FS-Net-style baseline, pose and size regressed directly)",
    )
    parser.add_argument("dataset", type=Path, help="dataset folder with train and val splits")
    parser.add_argument(
        "--method",
        choices=("point", "rgb", "fused"),
        default="point",
        help="segmentation method (default point); fused starts from an RGB model (--start-from) and takes the "
        "point features of a point model (--point-model)",
    )
    parser.add_argument("--out", type=Path, required=True, help="model file to write (.pt)")
    configs = (TrainConfig(), ImageTrainConfig(), ShapeTrainConfig(), PoseTrainConfig(), DIRECT_TRAIN)

    def defaults(name: str) -> str:
        point, rgb, shape, pose, direct = (getattr(c, name) for c in configs)
        return (
            f"default {point} (segmentation, point) / {rgb} (segmentation, rgb) / {shape} (shape) / {pose} (pose) / "
            f"{direct} (direct-pose)"
        )

    parser.add_argument("--epochs", type=int, help=defaults("epochs"))
    parser.add_argument("--scenes", type=int, help="training scenes used at most, " + defaults("max_train_scenes"))
    parser.add_argument("--val-scenes", type=int, help="validation scenes, " + defaults("val_scenes"))
    parser.add_argument("--seed", type=int, help=defaults("seed"))
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:1, ...")
    parser.add_argument("--templates", type=Path, help="shape: template folder (default: the shipped templates)")
    parser.add_argument(
        "--tune-also",
        type=Path,
        action="append",
        default=[],
        metavar="DATASET",
        help="segmentation: tune the grouping (point) or merging (rgb) on the mean over DATASET/val and the "
        "training dataset's val (repeatable), e.g. the same scenes simulated with --sensor ideal",
    )
    parser.add_argument(
        "--train-also",
        type=Path,
        action="append",
        default=[],
        metavar="DATASET",
        help="segmentation, rgb: DATASET/train renders the same training scenes with another sensor (simulated "
        "with the same --scenes and --seed, e.g. --sensor ideal); each training view is drawn from one of the "
        "renderings at random (repeatable)",
    )
    parser.add_argument(
        "--refine-also",
        type=Path,
        action="append",
        default=[],
        metavar="DATASET",
        help="segmentation, point: the proposal refiner also learns from the objects of DATASET/train (its "
        "first --scenes scenes; another dataset, e.g. more instances: docs/training.md); the backbone trains on "
        "the training dataset alone (repeatable)",
    )
    parser.add_argument(
        "--name-also",
        type=Path,
        action="append",
        default=[],
        metavar="DATASET",
        help="segmentation, rgb: the mask classifier also learns from the views of DATASET/train (its first "
        "--scenes scenes; another dataset, e.g. more instances: docs/rgb-segmentation.md); the 2D network trains "
        "on the training dataset alone (repeatable)",
    )
    parser.add_argument(
        "--instance-recolour",
        type=float,
        metavar="SHARE",
        help="segmentation, rgb: share of training views in which every object gets a random look of its own "
        f"(hue, saturation, brightness), 0-1 (default {ImageTrainConfig().instance_recolour})",
    )
    parser.add_argument(
        "--no-compile",
        dest="compile",
        action="store_false",
        default=None,  # not given: the trainer's default (TrainConfig.compile)
        help="segmentation, point: train the backbone eagerly instead of through torch.compile (slower; the "
        "same computation to rounding)",
    )
    parser.add_argument(
        "--start-from",
        type=Path,
        metavar="RGB_MODEL",
        help="segmentation, fused: the RGB model whose 2D network the fused one starts from (default: the shipped one)",
    )
    parser.add_argument(
        "--point-model",
        type=Path,
        help="segmentation, fused: the point model whose per-point features are carried into the views "
        "(default: the shipped one)",
    )
    parser.add_argument(
        "--fusion-context",
        choices=CONTEXTS,
        help="segmentation, fused: learn the affinity from the 2D and point features (points, the default) or from "
        "the 2D features alone (image: Context Prior without points, an ablation)",
    )
    parser.add_argument(
        "--affinity-lambda",
        type=float,
        metavar="LAMBDA",
        help=f"segmentation, fused: the paper's lambda in L_seg = L_ce - lambda (L_p + L_r + L_s) (default "
        f"{FusionConfig().lam:g}; 0 keeps the cross-entropy alone)",
    )
    parser.add_argument(
        "--ddp",
        action="store_true",
        help="data-parallel training (PyTorch DDP) over the processes torchrun starts: gloo on cpu, NCCL on cuda "
        "(a GPU a process); rank 0 writes MODEL and reports (README, Training on a cluster)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(run=run)


def _with_options(config: Config, args: argparse.Namespace) -> Config:
    """The task's defaults, with the options given on the command line (``run`` has refused
    the task-specific ones for the other tasks)."""
    given = {
        "epochs": args.epochs,
        "max_train_scenes": args.scenes,
        "val_scenes": args.val_scenes,
        "seed": args.seed,
        "device": args.device,
        "compile": args.compile,
        "instance_recolour": args.instance_recolour,
    }
    return replace(config, **{k: v for k, v in given.items() if v is not None})


def _trainer_options(args: argparse.Namespace) -> dict:
    """The keyword arguments both segmentation trainers take from the command line."""
    return {"progress": not args.quiet, "tune_also": args.tune_also}


def run(args: argparse.Namespace) -> int:
    """Check the options, then train (with ``--ddp``: this process's rank of the run)."""
    _check(args)
    if not args.ddp:
        return _train(args)
    from clutter_shape.torch_io import check_device
    from clutter_shape.training import distributed

    check_device(args.device)
    distributed.start(args.device)
    args.quiet = args.quiet or not distributed.is_main()
    try:
        return _train(args)
    except distributed.WorkerFinished:  # rank 0 finishes the run
        return 0
    finally:
        distributed.stop()


def _check(args: argparse.Namespace) -> None:
    """One-line errors for options that do not go together or name nothing."""
    for name in ("epochs", "scenes", "val_scenes"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ClutterShapeError(f"--{name.replace('_', '-')} must be at least 1")
    if args.seed is not None and args.seed < 0:
        raise ClutterShapeError(f"--seed must be 0 or more, got {args.seed}")
    if not args.dataset.is_dir():
        raise ClutterShapeError(f"dataset folder not found: {args.dataset}")
    extras = (
        ("--tune-also", args.tune_also),
        ("--train-also", args.train_also),
        ("--refine-also", args.refine_also),
        ("--name-also", args.name_also),
    )
    for option, others in extras:
        for other in others:
            if not other.is_dir():
                raise ClutterShapeError(f"{option}: dataset folder not found: {other}")
    image = args.task == "segmentation" and args.method in ("rgb", "fused")
    for option, others in (("--train-also", args.train_also), ("--name-also", args.name_also)):
        if others and not image:
            raise ClutterShapeError(f"{option} applies to segmentation with --method rgb or fused only")
    fused_options = (
        (args.start_from, "--start-from"),
        (args.point_model, "--point-model"),
        (args.fusion_context, "--fusion-context"),
        (args.affinity_lambda, "--affinity-lambda"),
    )
    for given, option in fused_options:
        if given is not None and (args.task, args.method) != ("segmentation", "fused"):
            raise ClutterShapeError(f"{option} applies to segmentation with --method fused only")
    for given, option in ((args.start_from, "--start-from"), (args.point_model, "--point-model")):
        if given is not None and not given.is_file():
            raise ClutterShapeError(f"{option}: model file not found: {given}")
    if args.affinity_lambda is not None and not 0.0 <= args.affinity_lambda < float("inf"):
        raise ClutterShapeError(f"--affinity-lambda must be 0 or more, got {args.affinity_lambda}")
    if args.instance_recolour is not None:
        if not image:
            raise ClutterShapeError("--instance-recolour applies to segmentation with --method rgb or fused only")
        if not 0.0 <= args.instance_recolour <= 1.0:  # also refuses nan
            raise ClutterShapeError(f"--instance-recolour must be a share from 0 to 1, got {args.instance_recolour}")
    for option, given in (("--refine-also", bool(args.refine_also)), ("--no-compile", args.compile is not None)):
        if given and (args.task, args.method) != ("segmentation", "point"):
            raise ClutterShapeError(f"{option} applies to segmentation with --method point only")
    if args.task in ("shape", "pose", "direct-pose"):
        if args.tune_also:
            raise ClutterShapeError(f"--tune-also applies to segmentation only ({args.task} has nothing to tune)")
        if args.templates is not None and args.task != "shape":
            raise ClutterShapeError("--templates applies to shape only")


def _train(args: argparse.Namespace) -> int:
    if args.task in ("shape", "pose", "direct-pose"):
        return _train_shape(args) if args.task == "shape" else _train_pose(args)
    if args.method in ("rgb", "fused"):
        return _train_rgb(args)
    from clutter_shape.segmentation.train import grouping_name, train_point_segmentation

    config = _with_options(TrainConfig(), args)
    options = _trainer_options(args)
    training = train_point_segmentation(args.dataset, args.out, config, refine_also=args.refine_also, **options)
    final, grouping = training["final_val"], training["grouping"]
    print(
        f"{args.out}: {training['train_scenes']} scenes, {len(training['history'])} epochs in "
        f"{training['seconds'] / 60:.1f} min ({'compiled' if training['compiled'] else 'eager'} backbone steps); "
        f"val mAP {100 * final['mAP']:.1f}, AP50 {100 * final['AP50']:.1f} with grouping {grouping_name(grouping)}"
    )
    return 0


def _train_shape(args: argparse.Namespace) -> int:
    from clutter_shape.shape.templates import load_templates
    from clutter_shape.shape.train import train_shape

    templates = load_templates(args.templates)
    config = _with_options(ShapeTrainConfig(), args)
    training = train_shape(args.dataset, args.out, config, templates=templates, progress=not args.quiet)
    final = training["final_val_cd_mm2"]
    print(
        f"{args.out}: {training['train_instances']} instances of {training['train_scenes']} scenes, "
        f"{len(training['history'])} epochs in {training['seconds'] / 60:.1f} min; val CD (mm^2) "
        + ", ".join(f"{mode} {value:.1f}" for mode, value in final.items())
    )
    return 0


def _train_pose(args: argparse.Namespace) -> int:
    """``train pose`` (the canonical-coordinate network) or ``train direct-pose`` (the baseline)."""
    direct = args.task == "direct-pose"
    if direct:
        from clutter_shape.pose.direct_train import train_direct as trainer
    else:
        from clutter_shape.pose.train import train_pose as trainer
    config = _with_options(DIRECT_TRAIN if direct else PoseTrainConfig(), args)
    training = trainer(args.dataset, args.out, config, progress=not args.quiet)
    final = training["final_val"]
    size = f", size error {final['size_mm']:.1f} mm" if direct else ""
    print(
        f"{args.out}: {training['train_instances']} instances of {training['train_scenes']} scenes, "
        f"{len(training['history'])} epochs in {training['seconds'] / 60:.1f} min; val {final['10deg5cm']:.1f}% "
        f"within 10 deg 5 cm, {final['5deg2cm']:.1f}% within 5 deg 2 cm, median {final['rotation_deg']:.1f} deg{size}"
    )
    return 0


def _train_rgb(args: argparse.Namespace) -> int:
    from clutter_shape.segmentation.rgb.config import FUSED_TRAIN, RGBSegConfig
    from clutter_shape.segmentation.rgb.train import train_rgb_segmentation

    fused = args.method == "fused"
    config = _with_options(FUSED_TRAIN if fused else ImageTrainConfig(), args)
    segmentation = RGBSegConfig()
    if fused:
        fusion = FusionConfig()
        if args.fusion_context is not None:
            fusion = replace(fusion, context=args.fusion_context)
        if args.affinity_lambda is not None:
            fusion = replace(fusion, lam=args.affinity_lambda)
        segmentation = replace(segmentation, fusion=fusion)
    training = train_rgb_segmentation(
        args.dataset,
        args.out,
        config,
        segmentation,
        train_also=args.train_also,
        name_also=args.name_also,
        start_from=args.start_from,
        point_model=args.point_model,
        **_trainer_options(args),
    )
    final = training["final_val"]
    after = training["resumed_after_epoch"]
    resumed = f" (this run resumed after epoch {after})" if after else ""
    print(
        f"{args.out}: {training['train_views']} views of {training['train_scenes']} scenes, "
        f"{len(training['history'])} epochs in {training['seconds'] / 60:.1f} min"
        f"{resumed}; "
        f"erosion {training['erosion']} px, {'any' if training['across_categories'] else 'one'} category, "
        f"h = {training['chamfer_threshold']:g} m^2; "
        f"val mAP {100 * final['mAP']:.1f}, AP50 {100 * final['AP50']:.1f} (2D mask mAP {100 * final['mask_mAP']:.1f})"
    )
    return 0
