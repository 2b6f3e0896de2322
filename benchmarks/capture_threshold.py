"""Single-view captures built from a validation split, predicted and scored as Table III: the
choice of ``PipelineConfig.single_view_min_score``.

    python benchmarks/capture_threshold.py data/val --out captures_val [--view 0] [--scenes 20]
        [--scores 0 0.1 0.15 0.2 0.25 0.3 0.4]

Each scene's view ``--view`` (0: the overhead camera) becomes a capture folder (spec section
1b: its colour and depth images and intrinsics, no extrinsics), so the table plane found in
its depth defines the world frame, as for a real single-camera capture. It is predicted at
minimum score 0, its objects are carried into the simulator's world frame through the
view's true extrinsics, and Table III scores them against the scene's truth at each
minimum score (every object the five views see counts as ground truth, so recall is low by
construction: only the ranking of thresholds matters). Use validation splits only.
"""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.capture import CAPTURE_FORMAT
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.evaluation.box_pr import evaluate_box_split
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.pipeline import Pipeline, PipelineConfig


def make_capture(scene_dir: Path, out: Path, view: int) -> None:
    """A one-view capture folder of a simulated scene's view, without extrinsics."""
    camera = json.loads((scene_dir / "scene_camera.json").read_text())[str(view)]
    for kind in ("rgb", "depth"):
        (out / kind).mkdir(parents=True, exist_ok=True)
        shutil.copy(scene_dir / kind / f"{view:06d}.png", out / kind / "0.png")
    capture = {
        "format": CAPTURE_FORMAT,
        "depth_scale": camera["depth_scale"],
        "views": [{"rgb": "rgb/0.png", "depth": "depth/0.png", "cam_K": camera["cam_K"]}],
    }
    (out / "capture.json").write_text(json.dumps(capture))


def world_of(camera) -> np.ndarray:
    """(4, 4) T_w2c of a camera."""
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = camera.R_w2c, camera.t_w2c
    return transform


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="folder for the captures and their predictions")
    parser.add_argument("--view", type=int, default=0)
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--scores", type=float, nargs="+", default=[0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4])
    args = parser.parse_args()

    pipeline = Pipeline(PipelineConfig(min_score=0.0, single_view_min_score=0.0))
    pred_root = args.out / "pred" / args.split.name
    for scene_dir in tqdm(scene_dirs(args.split)[: args.scenes], desc="captures", unit="scene"):
        capture = args.out / "captures" / scene_dir.name
        if not capture.is_dir():
            make_capture(scene_dir, capture, args.view)
        prediction = pipeline.predict(capture)
        to_sim = np.linalg.inv(world_of(load_scene(scene_dir).views[args.view].camera))
        to_sim = to_sim @ world_of(load_scene(capture).views[0].camera)
        prediction.objects = [
            replace(
                o,
                T_world_obj=to_sim @ o.T_world_obj,
                shape_points=transform_points(to_sim, o.shape_points).astype(np.float32),
                mesh_vertices=transform_points(to_sim, o.mesh_vertices),
            )
            for o in prediction.objects
        ]
        prediction.segmentation = replace(
            prediction.segmentation, points=transform_points(to_sim, prediction.segmentation.points).astype(np.float32)
        )
        prediction.save(pred_root / scene_dir.name)
    results = evaluate_box_split(args.split, args.out / "pred", min_scores=tuple(args.scores), progress=False)
    print(f"{args.split}: single-view captures of view {args.view}, Table III (%) at each minimum score")
    print("| min score | mAP | mAR | F1 | predictions / GT |")
    print("|---|---|---|---|---|")
    for score, result in results.items():
        r = result.overall
        cells = f"{r['mAP']:.2f} | {r['mAR']:.2f} | {r['F1']:.2f} | {r['predictions']} / {r['ground_truth']}"
        print(f"| {score:g} | {cells} |")


if __name__ == "__main__":
    main()
