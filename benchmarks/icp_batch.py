"""The pose stage's ICP, one row at a time against every row of a batch at once.

    python benchmarks/icp_batch.py data_test_kinect/test_hard [--scenes 5] [--repeat 3]

On a split's scenes (ground-truth segments), each segment's template is refined from 6
starts (its true pose turned by 8 degrees about random axes and moved by 1 cm: the size of
the re-ranking's candidate set), on 500 of its points for 5 rounds as the re-ranking does,
and each scene's segments from one start each on up to 1500 points for 10 rounds as the
final refinement does. Each is timed as ``refine_pose_and_scale`` row by row (how the
stage ran before the batch) and as one ``refine_poses_and_scales`` call (how it runs now),
in turns, ``--repeat`` times; the figures are the medians, with the largest difference
between the two answers (they follow the same steps, so it is rounding).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.objects.categories import get_category
from clutter_shape.pose.icp import (
    IcpConfig,
    IcpProblem,
    point_subset,
    refine_pose_and_scale,
    refine_poses_and_scales,
    template_samples,
)
from clutter_shape.pose.support import TableConfig
from clutter_shape.shape.estimate import segmentation_from_truth, segments_of
from clutter_shape.shape.pose import KnownPose
from clutter_shape.shape.templates import load_templates

CANDIDATES = 6


def perturbed(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    out = pose.copy()
    out[:3, :3] = Rotation.from_rotvec(np.radians(8.0) * axis / np.linalg.norm(axis)).as_matrix() @ pose[:3, :3]
    out[:3, 3] += 0.01 * shift / np.linalg.norm(shift)
    return out


def timed(run) -> tuple[float, np.ndarray]:
    start = time.perf_counter()
    out = run()
    return time.perf_counter() - start, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path)
    parser.add_argument("--scenes", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    templates, rng, table = load_templates(), np.random.default_rng(0), TableConfig()
    samples = {k: template_samples(t.vertices, t.faces, IcpConfig().samples, 0) for k, t in templates.items()}
    rerank_cfg, final_cfg = IcpConfig(iterations=5, max_points=500), IcpConfig()
    scenes = []
    for scene_dir in scene_dirs(args.split)[: args.scenes]:
        scene = load_scene(scene_dir)
        truth = fuse_scene(scene, with_labels=True)
        segments = segments_of(segmentation_from_truth(truth, {o.inst_id: o.category for o in scene.objects}))
        known = KnownPose(scene, truth)
        rows = [(s, known.pose(s)) for s in segments if len(s.points) >= 30 and known.pose(s) is not None]
        scenes.append([(s, pose, [perturbed(pose, rng) for _ in range(CANDIDATES)]) for s, pose in rows])
    objects = sum(len(rows) for rows in scenes)

    def rerank(batched: bool) -> np.ndarray:
        out = []
        for rows in scenes:
            for segment, _, starts in rows:
                base, normals = samples[segment.category]
                tied = get_category(segment.category).symmetric
                observed = point_subset(segment.points, rerank_cfg)
                alphas = np.ones((CANDIDATES, 3))
                if batched:
                    problem = IcpProblem(observed, base, normals)
                    poses, _ = refine_poses_and_scales(
                        [problem] * CANDIDATES,
                        np.stack(starts),
                        alphas,
                        rerank_cfg,
                        (1 / 3, 3.0),
                        np.full(CANDIDATES, tied),
                        True,
                        table,
                    )
                    out.extend(poses)
                else:
                    for start in starts:
                        pose, _ = refine_pose_and_scale(
                            observed, base, normals, start, np.ones(3), rerank_cfg, (1 / 3, 3.0), tied, True, table
                        )
                        out.append(pose)
        return np.stack(out)

    def final(batched: bool) -> np.ndarray:
        out = []
        for rows in scenes:
            tied = np.array([get_category(s.category).symmetric for s, _, _ in rows])
            starts = np.stack([starts[0] for _, _, starts in rows])
            if batched:
                problems = [IcpProblem(point_subset(s.points, final_cfg), *samples[s.category]) for s, _, _ in rows]
                poses, _ = refine_poses_and_scales(
                    problems, starts, np.ones((len(rows), 3)), final_cfg, (1 / 3, 3.0), tied, True, table
                )
                out.extend(poses)
            else:
                for (segment, _, _), start, round_ in zip(rows, starts, tied, strict=True):
                    settings = (final_cfg, (1 / 3, 3.0), bool(round_), True, table)
                    pose, _ = refine_pose_and_scale(
                        segment.points, *samples[segment.category], start, np.ones(3), *settings
                    )
                    out.append(pose)
        return np.stack(out)

    print(f"{len(scenes)} scenes of {args.split}, {objects} objects, {CANDIDATES} re-ranking starts each")
    for name, run in (
        ("re-ranking (6 starts, 500 points, 5 rounds)", rerank),
        ("final fit (1500 points, 10 rounds)", final),
    ):
        alone, batch, difference = [], [], 0.0
        for _ in range(args.repeat):
            seconds, one = timed(lambda run=run: run(False))
            alone.append(seconds)
            seconds, together = timed(lambda run=run: run(True))
            batch.append(seconds)
            difference = max(difference, float(np.abs(one - together).max()))
        a, b = 1000 * np.median(alone) / objects, 1000 * np.median(batch) / objects
        print(
            f"{name}: {a:.1f} ms an object row by row, {b:.1f} batched ({a / b:.2f}x); "
            f"largest difference {difference:.1e}"
        )


if __name__ == "__main__":
    main()
