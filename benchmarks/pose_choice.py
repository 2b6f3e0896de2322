"""How the estimated pose's settings score on validation scenes (ground-truth segments):
the share of instances within each pose threshold, per category, and the time per object.

    python benchmarks/pose_choice.py data/val [--scenes 20] [--model FILE] [--agreement 3]
        [--search-points 64] [--search-steps 15] [--final-steps 30] [--no-network]
        [--free-space 1.0] [--final icp|adam|both] [--icp-prior 1e-4] [--icp-iterations 10]
        [--table 1 1] [--table-margin 0.003] [--no-roll-starts] [--candidates 3] [--distinct 10]
        [--rerank-agreement 1] [--rerank-iterations 5] [--rerank-points 500] [--no-turns]
    python benchmarks/pose_choice.py data/val --perturb 15 2   # the fit alone, from true poses turned and shifted

Each scene's instances come from its ground-truth masks and are estimated as `estimate
--pose estimated` estimates them (``EstimatedPose`` with the shape stage's templates, then
``ShapeEstimator``), and scored with the spec's pose error (``evaluation.pose_eval``).
With ``--perturb DEG CM`` the poses are instead the true ones turned by DEG about a random
axis and moved by CM in a random direction, so only the final fit acts (``--final``): its
basin. ``--free-space 0`` scores the hypotheses on their points alone (no cameras). Use
validation splits only: the defaults were chosen this way (docs/pose.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.evaluation.pose_eval import METRICS, hits, instance_pose_error
from clutter_shape.pose.config import PoseEstimateConfig
from clutter_shape.pose.estimate import EstimatedPose
from clutter_shape.pose.views import depth_views
from clutter_shape.shape.estimate import ShapeEstimator, segmentation_from_truth, segments_of
from clutter_shape.shape.pose import FirstEstimate, KnownPose, Segment


class Perturbed:
    """True poses turned by ``degrees`` and moved by ``metres``, refitted as estimated ones are."""

    name = "perturbed"

    def __init__(self, known: KnownPose, estimated: EstimatedPose, degrees: float, metres: float, seed: int = 0):
        self.known, self.estimated = known, estimated
        self.degrees, self.metres, self.rng = degrees, metres, np.random.default_rng(seed)

    def poses(self, segments: list[Segment]) -> list[np.ndarray | None]:
        out = []
        for segment in segments:
            pose = self.known.pose(segment)
            if pose is not None:
                pose = pose.copy()
                axis, shift = self.rng.normal(size=3), self.rng.normal(size=3)
                turn = Rotation.from_rotvec(np.radians(self.degrees) * axis / np.linalg.norm(axis))
                pose[:3, :3] = turn.as_matrix() @ pose[:3, :3]
                pose[:3, 3] += self.metres * shift / np.linalg.norm(shift)
            out.append(pose)
        return out

    def refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:
        return self.estimated.refit(first)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="a validation split")
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--model", type=Path, help="pose model (default: the shipped one)")
    parser.add_argument("--shape-model", type=Path, help="shape model and its templates (default: the shipped one)")
    parser.add_argument("--no-network", action="store_true", help="the geometric starts and the fit's score alone")
    parser.add_argument("--agreement", type=float)
    parser.add_argument("--search-points", type=int)
    parser.add_argument("--search-steps", type=int)
    parser.add_argument("--final-steps", type=int)
    parser.add_argument("--perturb", type=float, nargs=2, metavar=("DEG", "CM"))
    parser.add_argument("--free-space", type=float, help="weight of the all-camera free-space cost")
    parser.add_argument("--final", choices=("adam", "icp", "both"))
    parser.add_argument("--icp-prior", type=float)
    parser.add_argument("--icp-iterations", type=int)
    parser.add_argument("--table", type=float, nargs=2, metavar=("SEARCH", "ICP"), help="weights of the table term")
    parser.add_argument("--table-margin", type=float, help="metres a sample may sink below the table for free")
    parser.add_argument("--candidates", type=int, help="hypotheses refined on every point and ranked again")
    parser.add_argument("--rerank-agreement", type=float, help="weight of the network's agreement in the re-ranking")
    parser.add_argument("--views", type=int, nargs="+", help="keep only these views of each scene (0 overhead)")
    parser.add_argument("--no-turns", action="store_true", help="re-rank the search's hypotheses alone")
    parser.add_argument("--rerank-iterations", type=int, help="ICP rounds per re-ranked candidate")
    parser.add_argument("--rerank-points", type=int, help="observed points per re-ranked candidate")
    parser.add_argument("--distinct", type=float, help="degrees between re-ranked candidates")
    parser.add_argument("--start-spacing", type=float, help="degrees within which a start repeats another")
    parser.add_argument("--no-network-turns", action="store_true")
    parser.add_argument("--no-revolution-starts", action="store_true")
    parser.add_argument("--no-roll-starts", action="store_true")
    args = parser.parse_args()

    config = PoseEstimateConfig(network=not args.no_network)
    if args.agreement is not None:
        config = replace(config, agreement=args.agreement)
    search = {"points": args.search_points, "steps": args.search_steps}
    config = replace(config, search=replace(config.search, **{k: v for k, v in search.items() if v is not None}))
    if args.final_steps is not None:
        config = replace(config, joint_fit=replace(config.joint_fit, steps=args.final_steps))
    if args.free_space is not None:
        config = replace(config, free_space=replace(config.free_space, weight=args.free_space))
    if args.table is not None:
        config = replace(config, table=replace(config.table, weight=args.table[0], icp_weight=args.table[1]))
    if args.table_margin is not None:
        config = replace(config, table=replace(config.table, margin=args.table_margin))
    rerank = {
        "candidates": args.candidates,
        "distinct": args.distinct,
        "agreement": args.rerank_agreement,
        "iterations": args.rerank_iterations,
        "points": args.rerank_points,
        "flips": False if args.no_turns else None,
    }
    config = replace(config, rerank=replace(config.rerank, **{k: v for k, v in rerank.items() if v is not None}))
    if args.start_spacing is not None:
        config = replace(config, start_spacing=args.start_spacing)
    config = replace(
        config,
        network_turns=not args.no_network_turns,
        revolution_starts=not args.no_revolution_starts,
        roll_starts=not args.no_roll_starts,
    )
    if args.final is not None:
        config = replace(config, final=args.final)
    icp = {"scale_prior": args.icp_prior, "iterations": args.icp_iterations}
    config = replace(config, icp=replace(config.icp, **{k: v for k, v in icp.items() if v is not None}))
    estimator = ShapeEstimator(args.shape_model)
    estimated = EstimatedPose(args.model, config, "cpu", estimator.fit_bank, estimator.model.config.scale_range)
    rows, seconds = [], 0.0
    for scene_dir in scene_dirs(args.split)[: args.scenes]:
        scene = load_scene(scene_dir)
        if args.views is not None:
            scene = dataclasses.replace(scene, views=[scene.views[i] for i in args.views])
        truth = fuse_scene(scene, with_labels=True)
        segments = segments_of(segmentation_from_truth(truth, {o.inst_id: o.category for o in scene.objects}))
        known = KnownPose(scene, truth)
        source = estimated.observing(depth_views(scene.views))
        if args.perturb is not None:
            source = Perturbed(known, source, args.perturb[0], args.perturb[1] / 100)
        start = time.perf_counter()
        result = estimator.estimate(segments, source)
        seconds += time.perf_counter() - start
        for obj, k in zip(result.objects, result.kept, strict=True):
            true_pose = known.pose(segments[k])
            true = next(o for o in scene.objects if o.T_world_obj is true_pose)
            errors = instance_pose_error(obj.T_world_obj, obj.extent, true)
            centre = float(np.linalg.norm(obj.T_world_obj[:3, 3] - true_pose[:3, 3]))
            rows.append({"category": obj.category, "centre_m": centre, **errors})
    met = [hits(r) for r in rows]
    near = 100 * np.mean([r["centre_m"] < 0.03 for r in rows])
    print(
        f"{args.split}: {len(rows)} instances, {1000 * seconds / max(len(rows), 1):.1f} ms per object (estimation), "
        f"{near:.1f}% of the centres within 3 cm"
    )
    print("| category | n | " + " | ".join(METRICS) + " | median deg | median mm |")
    print("|---" * (len(METRICS) + 5) + "|")
    names = sorted({r["category"] for r in rows})
    for name in [*names, "all"]:
        picked = [i for i, r in enumerate(rows) if name in ("all", r["category"])]
        shares = " | ".join(f"{100 * np.mean([met[i][m] for i in picked]):.1f}" for m in METRICS)
        angle = np.median([rows[i]["rotation_deg"] for i in picked])
        distance = 1000 * np.median([rows[i]["translation_m"] for i in picked])
        print(f"| {name} | {len(picked)} | {shares} | {angle:.1f} | {distance:.1f} |")
    mean = " | ".join(
        f"{np.mean([100 * np.mean([met[i][m] for i, r in enumerate(rows) if r['category'] == n]) for n in names]):.1f}"
        for m in METRICS
    )
    print(f"| mean over categories | {len(names)} | {mean} | | |")


if __name__ == "__main__":
    main()
