"""Time of `clutter-shape estimate` per object and per scene (ground-truth segmentation).

    python benchmarks/estimate.py data/test_hard [--model FILE] [--scenes 10] [--deform full] [--refine-steps 8]
    python benchmarks/estimate.py data/test_hard --pose estimated [--pose-model FILE]   # issue 12
    python benchmarks/estimate.py data/test_hard --no-variants   # main templates only: the variants' cost
    python benchmarks/estimate.py data/test_hard --no-surface-fit   # the paper's estimate: the fit's cost

For each scene the instances are taken from the ground-truth masks of the fused cloud
(read + fuse is timed apart, as `segment` does it too), then each is estimated as the command
does it: canonicalise, one batched network pass, deform, fit the surface, sample 4096 points,
place in the world.
Writing the PLY files is timed separately. The first scene warms up and is not counted.
With ``--pose estimated`` the pose (network, starts, search) is timed apart from the rest of
the estimation, which then includes the final joint fit of pose and scale (``refit``).
Targets (2-core CPU): <= 30 ms per object (issue 4, known poses); <= 30 ms per object for
the estimated pose including its fit (issue 12).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.dataset.shape_predictions import save_estimates
from clutter_shape.pose.views import depth_views
from clutter_shape.shape.config import EstimateConfig
from clutter_shape.shape.estimate import ShapeEstimator, renumbered, segmentation_from_truth, segments_of
from clutter_shape.shape.pose import FirstEstimate, KnownPose, PoseSource, Segment


class TimedPoses:
    """A pose source that times its source's ``poses``."""

    def __init__(self, source: PoseSource):
        self.source, self.name, self.seconds = source, source.name, 0.0

    def poses(self, segments: list[Segment]) -> list[np.ndarray | None]:
        start = time.perf_counter()
        out = self.source.poses(segments)
        self.seconds += time.perf_counter() - start
        return out

    def refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:  # timed with the estimation
        return self.source.refit(first)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="split folder, e.g. data/test_hard")
    parser.add_argument("--model", type=Path, help="default: the shipped model")
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--deform", default="full", choices=("full", "scale", "surface", "none"))
    parser.add_argument("--refine-steps", type=int, default=EstimateConfig().refine.steps)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-variants", action="store_true", help="deform only each category's main template")
    parser.add_argument("--no-surface-fit", action="store_true", help="leave the deformed template unfitted")
    parser.add_argument("--pose", choices=("known", "estimated"), default="known")
    parser.add_argument("--pose-model", type=Path, help="with --pose estimated (default: the shipped model)")
    args = parser.parse_args()

    defaults = EstimateConfig()
    config = replace(
        defaults,
        refine=replace(defaults.refine, steps=args.refine_steps),
        choice=replace(defaults.choice, variants=not args.no_variants),
        surface_fit=replace(defaults.surface_fit, enabled=not args.no_surface_fit),
    )
    estimator = ShapeEstimator(args.model, args.deform, config, device=args.device)
    estimated = None
    if args.pose == "estimated":
        from clutter_shape.pose.estimate import EstimatedPose

        estimated = EstimatedPose(
            args.pose_model, None, args.device, estimator.fit_bank, estimator.model.config.scale_range
        )
    dirs = scene_dirs(args.split)[: args.scenes + 1]
    if len(dirs) < 2:
        raise SystemExit(f"{args.split}: need at least 2 scenes (the first one only warms up)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for index, scene_dir in enumerate(dirs):
            start = time.perf_counter()
            scene = load_scene(scene_dir)
            truth = fuse_scene(scene, with_labels=True)
            segmentation = segmentation_from_truth(truth, {o.inst_id: o.category for o in scene.objects})
            fused = time.perf_counter()
            source = TimedPoses(
                estimated.observing(depth_views(scene.views)) if estimated is not None else KnownPose(scene, truth)
            )
            result = estimator.estimate(segments_of(segmentation), source)
            done = time.perf_counter()
            save_estimates(
                Path(tmp) / scene.name,
                scene.name,
                {},
                result.objects,
                result.skipped,
                renumbered(segmentation, result.kept),
            )
            written = time.perf_counter()
            if index > 0:
                rows.append((fused - start, done - fused, written - done, len(result.objects), source.seconds))
    fusion, estimate, write, objects, posing = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
    per_object = estimate / np.maximum(objects, 1)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(
        f"{len(rows)} scenes of {args.split}, {objects.mean():.1f} objects on average, --deform {args.deform}, "
        f"--refine-steps {args.refine_steps}, --pose {args.pose}"
    )
    print(
        f"estimation per object: {1000 * per_object.mean():.1f} ms mean, {1000 * per_object.max():.1f} ms worst scene"
    )
    print(
        f"per scene: estimation {estimate.mean():.3f} s | writing PLY files {write.mean():.3f} s | "
        f"read + fuse + ground-truth segments {fusion.mean():.2f} s"
    )
    if estimated is not None:
        pose_share = posing / np.maximum(objects, 1)
        print(
            f"of which the estimated pose (network, starts, search) per object: {1000 * pose_share.mean():.1f} ms "
            f"mean, {1000 * pose_share.max():.1f} ms worst scene; the rest (shape, final joint fit, surface fit) "
            f"{1000 * (per_object - pose_share).mean():.1f} ms"
        )
    print(f"peak memory: {peak:.2f} GB")


if __name__ == "__main__":
    main()
