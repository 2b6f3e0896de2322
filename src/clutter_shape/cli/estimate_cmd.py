"""``clutter-shape estimate``: shape estimation of every segmented instance."""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from clutter_shape.dataset.predictions import SEGMENTATION, Segmentation, load_segmentation
from clutter_shape.dataset.reader import is_scene, load_scene, scene_dirs
from clutter_shape.dataset.shape_predictions import OBJECTS, save_estimates
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.pose.config import PoseEstimateConfig
from clutter_shape.pose.icp import IcpConfig
from clutter_shape.pose.joint_fit import JointFitConfig
from clutter_shape.shape.config import DEFORM_MODES, EstimateConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "estimate",
        help="shape estimation per segmented instance (writes objects.json, shapes/, meshes/)",
        description="Estimate the complete shape of every instance of SCENE's segmentation into PRED "
        "(objects.json, shapes/<id>.ply, meshes/<id>.ply and the segmentation they index). Given a split "
        "folder, estimate every scene into PRED/<scene>/ (with --segmentation ROOT/<scene>), skipping scenes "
        "already done. Instances with too few points, or no pose, are skipped with a warning and listed "
        "under 'skipped' in objects.json; the segmentation written beside it drops them, so PRED must be "
        "another folder than the segmentation read.",
    )
    defaults = EstimateConfig()
    parser.add_argument("scene", type=Path, help="scene folder, or a split folder of scenes")
    parser.add_argument(
        "--segmentation", required=True, help="'gt' (the ground-truth masks) or a folder with segmentation.npz"
    )
    parser.add_argument(
        "--deform",
        choices=DEFORM_MODES,
        default="full",
        help="full: scale + surface (default); scale / surface: one transform; none: the undeformed template",
    )
    parser.add_argument(
        "--pose",
        choices=("known", "estimated"),
        default="known",
        help="known: the true pose from scene_objects.json (the paper's protocol, the default); estimated: "
        "from each instance's observed points and category alone (the pose model, --pose-model)",
    )
    parser.add_argument(
        "--pose-model", type=Path, help="with --pose estimated: pose model file (default: the shipped model)"
    )
    parser.add_argument(
        "--joint-fit-steps",
        type=int,
        help=f"with --pose estimated: rounds of the final fit of pose and scale to the observed points (ICP "
        f"iterations, default {IcpConfig().iterations}, or Adam steps with --final-fit adam, default "
        f"{JointFitConfig().steps}; 0: the search's winner as it is)",
    )
    parser.add_argument(
        "--final-fit",
        choices=("icp", "adam", "both"),
        help=f"with --pose estimated: the final fit of the winning pose (default {PoseEstimateConfig().final}: "
        "point-to-plane ICP on every observed point; adam: Adam steps on sampled points; both: Adam, then ICP)",
    )
    parser.add_argument(
        "--refine-steps",
        type=int,
        default=defaults.refine.steps,
        help="test-time fitting steps of the parameters to the observed points (default %(default)s; 0: the "
        "network's estimate as it is)",
    )
    parser.add_argument(
        "--no-variants",
        action="store_true",
        help="deform only each category's main template (default: also its variants, e.g. bottle.sprayer, "
        "keeping the one that fits the observed points best)",
    )
    _float_option(
        parser,
        "--variant-weight",
        "W",
        defaults.choice.weight,
        "in that choice, the weight of the template surface's distance to the observed points, capped "
        "at 1 cm, against the observed points' distance to the surface",
    )
    parser.add_argument(
        "--no-surface-fit",
        action="store_true",
        help="keep the template as the box cage and surface factor leave it (the paper's method; default: then "
        "move its vertices along their normals onto the observed points, smoothly)",
    )
    _float_option(
        parser,
        "--surface-fit-radius",
        "M",
        defaults.surface_fit.radius,
        "observed points farther than this from the template (m) pull nothing",
    )
    _float_option(
        parser,
        "--surface-fit-smoothness",
        "L",
        defaults.surface_fit.smoothness,
        "weight of the mesh Laplacian in that fit: higher moves neighbours more alike",
    )
    parser.add_argument("--out", type=Path, required=True, help="prediction folder")
    parser.add_argument("--model", type=Path, help="shape model file (default: the shipped model)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or warnings")
    parser.set_defaults(run=run)


def _float_option(parser: argparse.ArgumentParser, flag: str, metavar: str, default: float, text: str) -> None:
    parser.add_argument(flag, type=float, metavar=metavar, default=default, help=f"{text} (default %(default)s)")


def _jobs(args: argparse.Namespace) -> list[tuple[Path, Path | None, Path]]:
    """(scene, segmentation folder or None for gt, output folder) per scene to do."""
    gt = args.segmentation == "gt"
    seg_root = None if gt else Path(args.segmentation)
    if seg_root is not None and not seg_root.is_dir():
        raise ClutterShapeError(f"segmentation folder not found: {seg_root}")
    if is_scene(args.scene):
        return _apart([(args.scene, seg_root, args.out)])
    if not args.scene.is_dir():
        raise ClutterShapeError(f"scene folder not found: {args.scene}")
    scenes = scene_dirs(args.scene)
    if not scenes:
        raise ClutterShapeError(f"{args.scene} holds no scenes")
    if seg_root is not None and (seg_root / args.scene.name).is_dir():
        seg_root = seg_root / args.scene.name  # a method root holding ROOT/<split>/<scene>
    jobs = _apart([(s, None if seg_root is None else seg_root / s.name, args.out / s.name) for s in scenes])
    for _, seg, _ in jobs:
        if seg is not None and not (seg / SEGMENTATION).is_file():
            raise ClutterShapeError(f"no {SEGMENTATION} in {seg}: segment the split first")
    return [job for job in jobs if not (job[2] / OBJECTS).is_file()]


def check_same_scene(segmentation: Segmentation, cloud: FusedCloud, seg_dir: Path, tolerance: float = 0.01) -> None:
    """Refuse the segmentation of another scene: most of its points must lie on this scene's
    observed surface (within ``tolerance`` of its fused cloud; another method's cloud, fused
    otherwise, still does)."""
    if len(segmentation.points) == 0 or len(cloud.points) == 0:
        return
    distance, _ = cKDTree(cloud.points).query(segmentation.points, distance_upper_bound=tolerance, workers=-1)
    share = float(np.isfinite(distance).mean())
    if share < 0.5:
        raise ClutterShapeError(
            f"{seg_dir / SEGMENTATION}: only {100 * share:.0f}% of its points lie on the scene's observed surface: "
            "the segmentation of another scene?"
        )


def _apart(jobs: list[tuple[Path, Path | None, Path]]) -> list[tuple[Path, Path | None, Path]]:
    """``jobs``, refused when a scene's output folder is the segmentation folder it reads
    (compared per scene, once ``<scene>`` is appended to both: estimate rewrites the
    segmentation beside its objects, without the instances it skips)."""
    for _, seg, out in jobs:
        if seg is not None and seg.resolve() == out.resolve():
            raise ClutterShapeError(
                f"--out {out} is the segmentation folder it reads: estimate writes its own segmentation there "
                "(give another --out)"
            )
    return jobs


def run(args: argparse.Namespace) -> int:
    from clutter_shape.dataset.cloud import fuse_scene
    from clutter_shape.shape.estimate import ShapeEstimator, renumbered, segmentation_from_truth, segments_of
    from clutter_shape.shape.model_io import SHIPPED_SHAPE_MODEL
    from clutter_shape.shape.pose import KnownPose

    for option, given in (
        ("--pose-model", args.pose_model),
        ("--joint-fit-steps", args.joint_fit_steps),
        ("--final-fit", args.final_fit),
    ):
        if given is not None and args.pose != "estimated":
            raise ClutterShapeError(f"{option} applies to --pose estimated only")
    if args.joint_fit_steps is not None and args.joint_fit_steps < 0:
        raise ClutterShapeError(f"--joint-fit-steps must be 0 or more, got {args.joint_fit_steps}")
    if args.refine_steps < 0:
        raise ClutterShapeError(f"--refine-steps must be 0 or more, got {args.refine_steps}")
    if not args.variant_weight >= 0:
        raise ClutterShapeError(f"--variant-weight must be 0 or more, got {args.variant_weight}")
    if not (math.isfinite(args.surface_fit_radius) and args.surface_fit_radius > 0):
        raise ClutterShapeError(f"--surface-fit-radius must be above 0 and finite, got {args.surface_fit_radius}")
    if not (math.isfinite(args.surface_fit_smoothness) and args.surface_fit_smoothness >= 0):
        raise ClutterShapeError(
            f"--surface-fit-smoothness must be 0 or more and finite, got {args.surface_fit_smoothness}"
        )
    jobs = _jobs(args)
    defaults = EstimateConfig()
    config = replace(
        defaults,
        refine=replace(defaults.refine, steps=args.refine_steps),
        choice=replace(defaults.choice, variants=not args.no_variants, weight=args.variant_weight),
        surface_fit=replace(
            defaults.surface_fit,
            enabled=not args.no_surface_fit,
            radius=args.surface_fit_radius,
            smoothness=args.surface_fit_smoothness,
        ),
    )
    estimator = ShapeEstimator(args.model, args.deform, config, device=args.device)
    estimated = None
    if args.pose == "estimated":
        from clutter_shape.pose.estimate import EstimatedPose
        from clutter_shape.pose.model_io import SHIPPED_POSE_MODEL
        from clutter_shape.pose.views import depth_views

        pose_config = PoseEstimateConfig()
        if args.final_fit is not None:
            pose_config = replace(pose_config, final=args.final_fit)
        if args.joint_fit_steps is not None:
            pose_config = replace(
                pose_config,
                joint_fit=replace(pose_config.joint_fit, steps=args.joint_fit_steps),
                icp=replace(pose_config.icp, iterations=args.joint_fit_steps),
            )
        estimated = EstimatedPose(
            args.pose_model, pose_config, args.device, estimator.fit_bank, estimator.model.config.scale_range
        )
        pose_model = Path(args.pose_model or SHIPPED_POSE_MODEL)
    model_path = Path(args.model or SHIPPED_SHAPE_MODEL)
    method = {
        "segmentation": args.segmentation,
        "deform": args.deform,
        "pose": args.pose,
        "refine": asdict(config.refine),
        "template_choice": asdict(config.choice),
        "surface_fit": asdict(config.surface_fit),
        "model": str(model_path),
        "model_sha256": hashlib.sha256(model_path.read_bytes()).hexdigest(),
    }
    if estimated is not None:
        method.update(
            pose_model=str(pose_model),
            pose_model_sha256=hashlib.sha256(pose_model.read_bytes()).hexdigest(),
            pose_fit=asdict(estimated.config),
        )
    total_objects = total_skipped = 0
    for scene_dir, seg_dir, pred_dir in tqdm(jobs, desc="estimate", unit="scene", disable=args.quiet or len(jobs) < 2):
        scene = load_scene(scene_dir)
        needs_truth = seg_dir is None or estimated is None  # the masks' labels: gt segments, known poses
        truth = fuse_scene(scene, with_labels=True) if needs_truth else None
        if seg_dir is None:
            if scene.objects is None:
                raise ClutterShapeError(f"{scene_dir}: --segmentation gt needs scene_objects.json")
            segmentation = segmentation_from_truth(truth, {o.inst_id: o.category for o in scene.objects})
        else:
            segmentation = load_segmentation(seg_dir, len(CATEGORY_NAMES))
            observed = truth if truth is not None else fuse_scene(scene)
            check_same_scene(segmentation, observed, seg_dir)
        poses = estimated.observing(depth_views(scene.views)) if estimated is not None else KnownPose(scene, truth)
        result = estimator.estimate(segments_of(segmentation), poses)
        save_estimates(
            pred_dir, scene.name, method, result.objects, result.skipped, renumbered(segmentation, result.kept)
        )
        total_objects += len(result.objects)
        total_skipped += len(result.skipped)
        if result.skipped and not args.quiet:
            listed = "; ".join(f"#{s['segment']} {s['category']}: {s['reason']}" for s in result.skipped[:4])
            more = f" (+{len(result.skipped) - 4} more)" if len(result.skipped) > 4 else ""
            print(f"warning: {scene.name}: skipped {len(result.skipped)} instance(s): {listed}{more}", file=sys.stderr)
    print(f"{args.out}: {len(jobs)} scene(s), {total_objects} object(s) estimated, {total_skipped} skipped")
    return 0
