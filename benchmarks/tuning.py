"""Time of the point model's grouping tuning (``train._ProposalCache``, ``tune_grouping``), as
``train segmentation --method point`` runs it after the backbone.

    python benchmarks/tuning.py data/val data_ideal/val data_unseen/val [--model FILE] [--scenes 10]

The tuning sets are the first ``--scenes`` scenes of each split (``train``'s ``val_scenes``),
and the grouping starts from the defaults a training starts from (the model's networks,
``GroupingConfig()``), so the grid is scored as in README's point command. The tuning
groups each (link, shift) pair and scores its proposals with the refiner once, and every
setting reuses them; this prints the fusing time, the tuning time, the chosen setting, and
checks that setting against grouping and scoring it from scratch (``_grouped_ap`` without
the cache): its mAP on each set should agree to rounding.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from clutter_shape.dataset.cloud import load_samples
from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.segmentation.config import GroupingConfig, GroupingTuningConfig
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL, load_model
from clutter_shape.segmentation.train import _grouped_ap, _Prepared, grouping_name, tune_grouping, validation_outputs
from clutter_shape.training.engine import deterministic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("splits", type=Path, nargs="+", help="validation splits, e.g. data/val data_unseen/val")
    parser.add_argument("--model", type=Path, default=SHIPPED_POINT_MODEL)
    parser.add_argument("--scenes", type=int, default=10, help="first scenes of each split (train's val_scenes)")
    args = parser.parse_args()
    model = load_model(args.model)
    config = replace(model.config, grouping=GroupingConfig())
    began = time.perf_counter()
    sets = [[_Prepared(s, config) for s in load_samples(scene_dirs(split)[: args.scenes])] for split in args.splits]
    print(f"fusing {sum(map(len, sets))} scenes: {time.perf_counter() - began:.1f} s")
    began = time.perf_counter()
    with deterministic():
        best, table = tune_grouping(
            model.network, model.refiner, config, GroupingTuningConfig(), sets, "cpu", lambda line: None
        )
    print(f"tuning, {len(table)} settings: {time.perf_counter() - began:.1f} s")
    chosen = table[grouping_name(best)]
    print(f"chosen: {grouping_name(best)}")
    tried = replace(config, grouping=replace(config.grouping, **best))
    with deterministic():
        scratch = [
            _grouped_ap(items, validation_outputs(model.network, items, "cpu"), tried, model.refiner, "cpu").mAP
            for items in sets
        ]
    cached = ", ".join(f"{100 * v:.4f}" for v in chosen["mAP_per_set"])
    print(f"mAP per set, tuning: {cached}; from scratch: {', '.join(f'{100 * v:.4f}' for v in scratch)}")


if __name__ == "__main__":
    main()
