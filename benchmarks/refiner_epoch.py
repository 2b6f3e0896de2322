"""Time of a refiner training epoch with its batches drawn ahead in a thread (as ``train``
runs it) and with a plain loop that draws each batch before training on it.

    python benchmarks/refiner_epoch.py data/train --scenes 60 --epochs 3

One thread draws the batches in order, so both forms draw the same examples and train the
same weights bit for bit (checked here, and by ``tests/test_point_segmentation.py``); this
prints seconds per epoch of each form (deterministic algorithms on, as ``train`` runs them),
the ratio, and whether the weights agree.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import torch

from clutter_shape.dataset.cloud import load_samples
from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation import refine
from clutter_shape.segmentation.config import PointSegConfig
from clutter_shape.training.engine import deterministic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="a split of training scenes, e.g. data/train")
    parser.add_argument("--scenes", type=int, default=60)
    parser.add_argument("--epochs", type=int, default=3, help="refiner epochs per form")
    args = parser.parse_args()
    config = PointSegConfig()
    settings = replace(config.refine, epochs=args.epochs)
    samples = load_samples(scene_dirs(args.split)[: args.scenes])
    examples = refine.ProposalExamples(samples, config.grouping.min_points, settings.scale_range)
    print(f"{len(examples)} instances of {len(samples)} scenes of {args.split}, {args.epochs} epochs per form")
    ahead = refine.prefetched
    forms = (("plain loop (draw, then train)", lambda make, items: map(make, items)), ("drawn ahead, as train", ahead))
    seconds, weights = {}, {}
    for name, prefetched in forms:
        refine.prefetched = prefetched
        began = time.perf_counter()
        with deterministic():
            network = refine.train_refiner(examples, len(CATEGORY_NAMES), settings, "cpu")
        seconds[name] = (time.perf_counter() - began) / args.epochs
        weights[name] = list(network.state_dict().values())
        print(f"{name:32s} {seconds[name]:.2f} s per epoch")
    refine.prefetched = ahead
    plain, drawn = (seconds[name] for name, _ in forms)
    same = all(torch.equal(a, b) for a, b in zip(*weights.values(), strict=True))
    print(f"ratio {drawn / plain:.2f}x; same weights bit for bit: {same}")


if __name__ == "__main__":
    main()
