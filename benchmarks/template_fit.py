"""How well each category template fits a library's instances once scaled to their boxes,
in the canonical frame and turned by the three other rotations a frame's signs allow.

    python benchmarks/template_fit.py --library procedural --split train --categories banana,bottle,pear
    python benchmarks/template_fit.py --library ycb+procedural --split train --templates other/templates
    python benchmarks/template_fit.py --library procedural --categories bottle --by style

Each instance's surface and the template's are sampled (``--points``), the template is
stretched per axis to the instance's bounding box (the best a box-cage scale alone could
do), and the spec's chamfer distance (mm^2) is taken. The columns are the template as it
is and turned 180 degrees about z, x and y. A frame convention that disagrees with the
template's shows as a turned column far below the first one; the docs
(``docs/object-library.md``) quote these figures for the banana generator. A category with
template variants (``bottle.sprayer``) gets a row per template, and a last row, "nearest",
with each instance's nearest template as is and how often that is the template of the
instance's own kind (``--by``: rows per value of a procedural parameter, e.g. the
bottle's ``style``; a variant's own kind is its parameter value, the main template's
every other). Test meshes are left out unless ``--split test`` is asked for.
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
from clutter_shape.shape.config import TemplateConfig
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
    parser.add_argument("--by", help="a procedural parameter: one row per template and value of it")
    args = parser.parse_args()
    variants = TemplateConfig().variants
    templates = load_templates(args.templates)
    wanted = args.categories.split(",") if args.categories else list(CATEGORY_NAMES)
    keys = {c: [k for k, t in sorted(templates.items()) if t.category == c] for c in wanted}
    library = load_library(args.library)
    splits = ("train", "both") if args.split == "train" else ("test",)
    sampled = {
        k: trimesh.sample.sample_surface(templates[k].mesh, args.points, seed=0)[0] for c in wanted for k in keys[c]
    }
    rows: dict[str, list[list[float]]] = defaultdict(list)
    nearest_is_own: dict[str, list[bool]] = defaultdict(list)
    for model in library.models:
        if not keys.get(model.category) or model.split not in splits:
            continue
        params = model.procedural.params if model.procedural is not None else {}
        group = f" ({args.by} {params[args.by]:g})" if args.by and args.by in params else ""
        truth = trimesh.sample.sample_surface(library.mesh(model).trimesh, args.points, seed=1)[0]
        tree = cKDTree(truth)  # one tree for the turns of every template
        per_key = []
        for key in keys[model.category]:
            turned = [_boxed(sampled[key] @ r.T, truth) for r in TURNS.values()]
            per_key.append([1e6 * chamfer_distance(t, truth, tree_b=tree) for t in turned])
            rows[key + group].append(per_key[-1])
        if len(per_key) > 1:
            nearest = keys[model.category][int(np.argmin([v[0] for v in per_key]))]
            mine = [v.key for v in variants if v.key in keys[model.category] and v.matches(model.category, params)]
            nearest_is_own[f"{model.category}, nearest{group}"].append(nearest == (mine[0] if mine else model.category))
            rows[f"{model.category}, nearest{group}"].append([min(v[0] for v in per_key)] + [np.nan] * (len(TURNS) - 1))
    print(f"library {library.name}, {args.split} models; chamfer distance (mm^2) of the boxed template")
    print("| template | models | " + " | ".join(TURNS) + " | frame fits best |")
    print("|---|---|" + "---|" * (len(TURNS) + 1))
    for name in wanted:
        for key in sorted(r for r in rows if r == name or r.startswith((name + ".", name + " ", name + ","))):
            values = np.array(rows[key])
            if key in nearest_is_own:
                share = 100 * float(np.mean(nearest_is_own[key]))
                print(f"| {key} | {len(values)} | {values[:, 0].mean():.1f} | own kind's template {share:.0f}% |||")
                continue
            best = float((values.argmin(axis=1) == 0).mean())
            means = " | ".join(f"{v:.1f}" for v in values.mean(axis=0))
            print(f"| {key} | {len(values)} | {means} | {100 * best:.0f}% |")


if __name__ == "__main__":
    main()
