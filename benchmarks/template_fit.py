"""How well each category template fits a library's instances once scaled to their boxes,
in the canonical frame and turned by the three other rotations a frame's signs allow.

    python benchmarks/template_fit.py --library procedural --split train --categories banana,bottle,pear
    python benchmarks/template_fit.py --library ycb+procedural --split train --templates other/templates

Each instance's surface and the template's are sampled (``--points``), the template is
stretched per axis to the instance's bounding box (the best a box-cage scale alone could
do), and the spec's chamfer distance (mm^2) is taken. The columns are the template as it
is and turned 180 degrees about z, x and y. A frame convention that disagrees with the
template's shows as a turned column far below the first one; the docs
(``docs/object-library.md``) quote these figures for the banana generator. Test meshes are
left out unless ``--split test`` is asked for.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from clutter_shape.geometry.chamfer import chamfer_distance
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.library import load_library
from clutter_shape.shape.templates import load_templates

TURNS = {
    "as is": np.eye(3),
    "z 180": np.diag([-1.0, -1.0, 1.0]),
    "x 180": np.diag([1.0, -1.0, -1.0]),
    "y 180": np.diag([-1.0, 1.0, -1.0]),
}


def _boxed(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``points`` stretched per axis and moved onto the bounding box of ``target``."""
    low, high = points.min(axis=0), points.max(axis=0)
    t_low, t_high = target.min(axis=0), target.max(axis=0)
    return (points - 0.5 * (low + high)) * ((t_high - t_low) / (high - low)) + 0.5 * (t_low + t_high)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--library", default="procedural", help="library spec, as simulate --library takes")
    parser.add_argument("--split", choices=("train", "test"), default="train", help="train: train and both models")
    parser.add_argument("--categories", help="comma-separated (default: every category with a template)")
    parser.add_argument("--templates", type=Path, help="template folder (default: the shipped templates)")
    parser.add_argument("--points", type=int, default=4096)
    args = parser.parse_args()
    templates = load_templates(args.templates)
    wanted = args.categories.split(",") if args.categories else [c for c in CATEGORY_NAMES if c in templates]
    library = load_library(args.library)
    splits = ("train", "both") if args.split == "train" else ("test",)
    sampled = {name: trimesh.sample.sample_surface(templates[name].mesh, args.points, seed=0)[0] for name in wanted}
    rows: dict[str, list[list[float]]] = defaultdict(list)
    for model in library.models:
        if model.category not in wanted or model.split not in splits:
            continue
        truth = trimesh.sample.sample_surface(library.mesh(model).trimesh, args.points, seed=1)[0]
        tree = cKDTree(truth)  # one tree for the four turns
        template = sampled[model.category]
        turned = [_boxed(template @ r.T, truth) for r in TURNS.values()]
        rows[model.category].append([1e6 * chamfer_distance(t, truth, tree_b=tree) for t in turned])
    print(f"library {library.name}, {args.split} models; chamfer distance (mm^2) of the boxed template")
    print("| category | models | " + " | ".join(TURNS) + " | frame fits best |")
    print("|---|---|" + "---|" * (len(TURNS) + 1))
    for name in wanted:
        if not rows[name]:
            continue
        values = np.array(rows[name])
        best = float((values.argmin(axis=1) == 0).mean())
        means = " | ".join(f"{v:.1f}" for v in values.mean(axis=0))
        print(f"| {name} | {len(values)} | {means} | {100 * best:.0f}% |")


if __name__ == "__main__":
    main()
