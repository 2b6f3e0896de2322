"""``clutter-shape predict``: segmentation, pose and shape of a scene in one pass (``Pipeline``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from clutter_shape.dataset.reader import is_scene, scene_dirs
from clutter_shape.dataset.shape_predictions import OBJECTS
from clutter_shape.errors import ClutterShapeError


def add_parser(sub: argparse._SubParsersAction) -> None:
    from clutter_shape.pipeline import PipelineConfig

    defaults = PipelineConfig()
    parser = sub.add_parser(
        "predict",
        help="segment (fused) + estimate pose and shape with the shipped models, the cloud fused once",
        description="Predict the objects of SCENE into PRED (objects.json, shapes/, meshes/, segmentation.npz, "
        "view_masks.npz): the fused segmentation, each instance's estimated pose (or the true one with --pose "
        "known) and its complete shape, every model loaded once. Given a split folder, predict every scene into "
        "PRED/<scene>/, skipping scenes already done.",
    )
    parser.add_argument("scene", type=Path, help="scene folder, or a split folder of scenes")
    parser.add_argument("--out", type=Path, required=True, help="prediction folder")
    choices = {
        "--pose": (
            ("estimated", "known"),
            defaults.pose,
            "estimated: from each instance's points and category alone (default); known: the true pose from "
            "scene_objects.json (the paper's protocol)",
        ),
        "--method": (
            ("ours", "direct"),
            defaults.method,
            "ours: estimated pose, then the deformed and fitted template (default); direct: the FS-Net-style "
            "baseline of Table III, pose and size regressed directly, the template stretched to that size",
        ),
    }
    for flag, (options, default, text) in choices.items():
        parser.add_argument(flag, choices=options, default=default, help=text)
    parser.add_argument(
        "--min-score",
        type=float,
        default=defaults.min_score,
        metavar="S",
        help="drop instances the segmenter scores below S, 0..1 (default %(default)s, chosen on validation for "
        "Table III's F1)",
    )
    parser.add_argument("--segmentation-model", type=Path, help="fused segmentation model (default: shipped)")
    parser.add_argument("--point-model", type=Path, help="the point model the fused model was trained with")
    parser.add_argument("--shape-model", type=Path, help="shape model (default: shipped)")
    parser.add_argument("--pose-model", type=Path, help="pose model, with --pose estimated (default: shipped)")
    parser.add_argument(
        "--direct-model", type=Path, help="the baseline's model, with --method direct (default: shipped)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or stage times")
    parser.set_defaults(run=run)


def _jobs(scene: Path, out: Path) -> list[tuple[Path, Path]]:
    """(scene, prediction folder) of each scene still to do."""
    if is_scene(scene):
        return [(scene, out)]
    if not scene.is_dir():
        raise ClutterShapeError(f"scene folder not found: {scene}")
    scenes = scene_dirs(scene)
    if not scenes:
        raise ClutterShapeError(f"{scene} holds no scenes")
    return [(s, out / s.name) for s in scenes if not (out / s.name / OBJECTS).is_file()]


def run(args: argparse.Namespace) -> int:
    from clutter_shape.pipeline import Pipeline, PipelineConfig

    if args.pose_model is not None and (args.pose != "estimated" or args.method != "ours"):
        raise ClutterShapeError("--pose-model applies to --pose estimated with --method ours only")
    if args.direct_model is not None and args.method != "direct":
        raise ClutterShapeError("--direct-model applies to --method direct only")
    if args.method == "direct" and args.pose == "known":
        raise ClutterShapeError("--method direct regresses its own poses: it has no --pose known")
    if not 0.0 <= args.min_score <= 1.0:
        raise ClutterShapeError(f"--min-score must lie in 0..1, not {args.min_score}")
    for flag, path in (
        ("--segmentation-model", args.segmentation_model),
        ("--point-model", args.point_model),
        ("--shape-model", args.shape_model),
        ("--pose-model", args.pose_model),
        ("--direct-model", args.direct_model),
    ):
        if path is not None and not path.is_file():
            raise ClutterShapeError(f"{flag}: model file not found: {path}")
    single = is_scene(args.scene)
    jobs = _jobs(args.scene, args.out)
    config = PipelineConfig(
        method=args.method,
        pose=args.pose,
        min_score=args.min_score,
        device=args.device,
        segmentation_model=args.segmentation_model,
        point_model=args.point_model,
        shape_model=args.shape_model,
        pose_model=args.pose_model,
        direct_model=args.direct_model,
    )
    pipeline = Pipeline(config)
    totals: dict[str, float] = {}
    found = 0
    for scene_dir, pred_dir in tqdm(jobs, desc="predict", unit="scene", disable=args.quiet or len(jobs) < 2):
        prediction = pipeline.predict(scene_dir)
        prediction.save(pred_dir)
        found += len(prediction.objects)
        for stage, seconds in prediction.seconds.items():
            totals[stage] = totals.get(stage, 0.0) + seconds
    if single:
        print(f"{args.out / OBJECTS}: {found} object(s)")
    else:
        print(f"{args.out}: {len(jobs)} scene(s) predicted, {found} object(s)")
    if jobs and not args.quiet:
        times = ", ".join(f"{stage} {seconds / len(jobs):.2f} s" for stage, seconds in totals.items())
        print(f"per scene: {times}")
    return 0
