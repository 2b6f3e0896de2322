"""Time and peak memory of `clutter-shape predict` per scene, split by stage.

    python benchmarks/predict.py data_test_kinect/test_hard [--scenes 10] [--repeat 3] [--pose estimated|known]

Each scene goes through ``Pipeline.predict`` and ``Prediction.save`` exactly as the command
runs them: read and fuse the five views, the fused segmentation (2D network, point
network, merging, naming), pose and shape of every kept instance, writing the files (into
a temporary folder). Beside the fusion it prints the time to decode the views' PNGs alone,
so the ratio of the fusion to plain decoding shows. The first scene warms up and is not
counted. With ``--repeat R`` each scene is predicted R times and its fastest run is its time
(the ``timeit`` convention: on a shared machine the slower runs measure the neighbours), the
stage split taken from that run; the mean over every run is printed too. Target (issue 13,
15-object scene, 2 CPU cores): <= 2.0 s a scene end to end, peak <= 3 GB, fusion <= 0.25 s.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.pipeline import Pipeline, PipelineConfig


def decode_seconds(scene_dir: Path) -> float:
    """Seconds to decode every RGB and depth PNG of a scene (nothing else)."""
    start = time.perf_counter()
    for png in sorted((scene_dir / "rgb").glob("*.png")) + sorted((scene_dir / "depth").glob("*.png")):
        np.asarray(Image.open(png))
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="split folder, e.g. data_test_kinect/test_hard")
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=1, help="runs per scene; its fastest counts (default 1)")
    parser.add_argument("--pose", choices=("estimated", "known"), default="estimated")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    pipeline = Pipeline(PipelineConfig(pose=args.pose, device=args.device))
    dirs = scene_dirs(args.split)[: args.scenes + 1]
    if len(dirs) < 2:
        raise SystemExit(f"{args.split}: need at least 2 scenes (the first one only warms up)")
    if args.repeat < 1:
        raise SystemExit("--repeat must be 1 or more")
    rows, every, objects, decode = [], [], [], []
    with tempfile.TemporaryDirectory() as out:
        for index, scene_dir in enumerate(dirs):
            runs = []
            for _ in range(args.repeat if index > 0 else 1):
                start = time.perf_counter()
                prediction = pipeline.predict(load_scene(scene_dir))  # a fresh load: nothing decoded yet
                prediction.save(Path(out) / scene_dir.name)
                runs.append({"total": time.perf_counter() - start, **prediction.seconds})
            if index > 0:
                rows.append(min(runs, key=lambda run: run["total"]))
                every += [run["total"] for run in runs]
                objects.append(len(prediction.objects))
                decode.append(decode_seconds(scene_dir))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
    print(f"predict --pose {args.pose}: {len(rows)} scenes of {args.split} ({np.mean(objects):.1f} objects on average)")
    fastest = f" (each scene's fastest of {args.repeat} runs; every run: {np.mean(every):.2f} s mean)"
    print(
        f"per scene: {mean['total']:.2f} s mean, {max(r['total'] for r in rows):.2f} s max"
        + (fastest if args.repeat > 1 else "")
    )
    stages = " | ".join(f"{key} {mean[key]:.2f} s" for key in ("fuse", "segment", "shape", "write"))
    print(f"  {stages}  (reading included in fuse)")
    print(f"  per object, pose and shape: {1000 * mean['shape'] / max(np.mean(objects), 1e-9):.1f} ms")
    ratio = mean["fuse"] / max(np.mean(decode), 1e-9)
    print(f"  decoding the PNGs alone: {np.mean(decode):.3f} s; read + fuse is {ratio:.1f}x that")
    print(f"peak memory: {peak:.2f} GB")


if __name__ == "__main__":
    main()
