"""How often a point model's proposal refiner names the category of a whole ground-truth
object, and what it takes each category for.

    python benchmarks/refiner_accuracy.py data/val data_unseen/val --model old.pt --model new.pt [--views 1 --views 8]

Every object of a split's fused clouds with at least 30 points is one proposal (its exact
points, sampled as `segment` samples a proposal's), so the figure measures
the refiner alone, apart from the grouping. README and docs/training.md quote it for the
refiner trained on more objects (`train segmentation --refine-also`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL, load_model
from clutter_shape.segmentation.refine import score_proposals
from clutter_shape.segmentation.samples import load_samples


def objects(split: Path, min_points: int = 30) -> list[tuple[np.ndarray, list[np.ndarray], list[int]]]:
    """Per scene of ``split``: its fused points, the point indices of every ground-truth
    object with ``min_points`` or more, and their categories."""
    found = []
    for sample in load_samples(scene_dirs(split)):
        kept = [(np.flatnonzero(sample.instance == i), c) for i, c in sample.instance_category.items()]
        kept = [(members, c) for members, c in kept if len(members) >= min_points]
        found.append((sample.points, [m for m, _ in kept], [int(c) for _, c in kept]))
    return found


def confusion(
    model_path: Path, found: list[tuple[np.ndarray, list[np.ndarray], list[int]]], views: int | None = None
) -> np.ndarray:
    """(c, c) counts, rows the true category, columns the refiner's argmax, each object scored
    in ``views`` views (default: the model's ``GroupingConfig.refiner_views``)."""
    model = load_model(model_path)
    if model.refiner is None:
        raise SystemExit(f"{model_path}: this point model has no refiner")
    counts = np.zeros((len(CATEGORY_NAMES), len(CATEGORY_NAMES)), int)
    for points, members, categories in found:
        views = model.config.grouping.refiner_views if views is None else views
        probabilities, _ = score_proposals(model.refiner, points, members, model.config.refine.points, "cpu", views)
        np.add.at(counts, (np.asarray(categories, int), probabilities.argmax(axis=1)), 1)
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("splits", type=Path, nargs="+", help="split folders (scenes with masks)")
    parser.add_argument("--model", type=Path, action="append", help="point model files (default: the shipped one)")
    parser.add_argument(
        "--views", type=int, action="append", help="refiner views to score each object in (default: each model's)"
    )
    args = parser.parse_args()
    models = args.model or [SHIPPED_POINT_MODEL]
    for split in args.splits:
        found = objects(split)
        print(f"{split}: {sum(len(c) for _, _, c in found)} objects")
        for model_path in models:
            for views in args.views or [None]:
                counts = confusion(model_path, found, views)
                accuracy = 100 * np.trace(counts) / max(counts.sum(), 1)
                print(f"  {model_path}{'' if views is None else f' ({views} views)'}: {accuracy:.1f}% named right")
                for name, row in zip(CATEGORY_NAMES, counts, strict=True):
                    if row.sum():
                        taken = ", ".join(f"{CATEGORY_NAMES[j]} {row[j]}" for j in np.argsort(-row)[:3] if row[j])
                        print(f"    {name:9s} {100 * row[CATEGORY_NAMES.index(name)] / row.sum():5.1f}%  ({taken})")


if __name__ == "__main__":
    main()
