"""How often a point model's proposal refiner names the category of a whole ground-truth
object, and what it takes each category for.

    python benchmarks/refiner_accuracy.py data/val data_unseen/val --model old.pt --model new.pt [--views 1 --views 8]
    python benchmarks/refiner_accuracy.py data/val data_unseen/val --train data/train --train data_more/train \
        --local-geometry 0 --local-geometry 16 [--epochs 30]

With ``--train``, refiners are trained alone first, as `train segmentation --method point`
trains its refiner (the ground-truth objects of the first 300 scenes of each split, the
default `RefineConfig` but for ``--local-geometry`` and ``--epochs``), and scored like model
files: an ablation of the refiner that does not need a backbone.

Every object of a split's fused clouds with at least 30 points is one proposal (its exact
points, sampled as `segment` samples a proposal's), so the figure measures
the refiner alone, apart from the grouping. README and docs/training.md quote it for the
refiner trained on more objects (`train segmentation --refine-also`).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from clutter_shape.dataset.cloud import load_samples
from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.config import GroupingConfig, RefineConfig, TrainConfig
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL, load_model
from clutter_shape.segmentation.refine import ProposalExamples, ProposalNet, score_proposals, train_refiner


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
    refiner: ProposalNet, count: int, found: list[tuple[np.ndarray, list[np.ndarray], list[int]]], views: int
) -> np.ndarray:
    """(c, c) counts, rows the true category, columns the refiner's argmax, each object
    sampled at ``count`` points and scored in ``views`` views."""
    counts = np.zeros((len(CATEGORY_NAMES), len(CATEGORY_NAMES)), int)
    for points, members, categories in found:
        probabilities, _ = score_proposals(refiner, points, members, count, "cpu", views)
        np.add.at(counts, (np.asarray(categories, int), probabilities.argmax(axis=1)), 1)
    return counts


def model_refiner(path: Path) -> tuple[ProposalNet, int, int]:
    """A point model file's refiner, its point count and its views."""
    model = load_model(path)
    if model.refiner is None:
        raise SystemExit(f"{path}: this point model has no refiner")
    return model.refiner, model.config.refine.points, model.config.grouping.refiner_views


def trained_refiner(splits: list[Path], local_geometry: int, epochs: int) -> tuple[ProposalNet, int, int]:
    """A refiner trained alone on the ground-truth objects of ``splits``, as the training
    does, its point count and one view (as ``model_refiner`` returns a file's)."""
    config = replace(RefineConfig(), local_geometry=local_geometry, epochs=epochs)
    scenes = [d for split in splits for d in scene_dirs(split)[: TrainConfig().max_train_scenes]]
    examples = ProposalExamples(load_samples(scenes), GroupingConfig().min_points, config.scale_range)
    settings = f"local geometry {local_geometry}, {epochs} epochs"
    print(f"training a refiner ({settings}) on {len(examples)} objects ...", flush=True)
    refiner = train_refiner(examples, len(CATEGORY_NAMES), config, "cpu", lambda line: print(line, flush=True))
    return refiner, config.points, 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("splits", type=Path, nargs="+", help="split folders (scenes with masks)")
    parser.add_argument("--model", type=Path, action="append", help="point model files (default: the shipped one)")
    parser.add_argument(
        "--views", type=int, action="append", help="refiner views to score each object in (default: each model's)"
    )
    parser.add_argument("--train", type=Path, action="append", help="train refiners alone on these train splits")
    parser.add_argument(
        "--local-geometry", type=int, action="append", help="with --train: RefineConfig.local_geometry of each refiner"
    )
    parser.add_argument(
        "--epochs",
        type=int,
        help=f"with --train: RefineConfig.epochs of the refiners (default {RefineConfig().epochs})",
    )
    args = parser.parse_args()
    if (args.local_geometry or args.epochs is not None) and not args.train:
        raise SystemExit("--local-geometry and --epochs train a refiner: name its training splits with --train")
    epochs = RefineConfig().epochs if args.epochs is None else args.epochs
    if epochs < 1:
        raise SystemExit(f"--epochs must be at least 1, not {epochs}")
    refiners = {str(path): model_refiner(path) for path in args.model or ([] if args.train else [SHIPPED_POINT_MODEL])}
    for neighbours in args.local_geometry or ([RefineConfig().local_geometry] if args.train else []):
        name = f"refiner with local geometry {neighbours}, {epochs} epochs"
        refiners[name] = trained_refiner(args.train, neighbours, epochs)
    for split in args.splits:
        found = objects(split)
        print(f"{split}: {sum(len(c) for _, _, c in found)} objects")
        for name, (refiner, count, own_views) in refiners.items():
            for views in args.views or [own_views]:
                counts = confusion(refiner, count, found, views)
                accuracy = 100 * np.trace(counts) / max(counts.sum(), 1)
                print(f"  {name}{'' if not args.views else f' ({views} views)'}: {accuracy:.1f}% named right")
                for category, row in zip(CATEGORY_NAMES, counts, strict=True):
                    if row.sum():
                        taken = ", ".join(f"{CATEGORY_NAMES[j]} {row[j]}" for j in np.argsort(-row)[:3] if row[j])
                        share = 100 * row[CATEGORY_NAMES.index(category)] / row.sum()
                        print(f"    {category:9s} {share:5.1f}%  ({taken})")


if __name__ == "__main__":
    main()
