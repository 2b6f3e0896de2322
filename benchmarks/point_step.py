"""Time of a point-network training step with the kNN block as it is (projection before the
gather, ``max``) and in its textbook form (gather, concatenate, one linear map, ``amax``),
eagerly and through torch.compile.

    python benchmarks/point_step.py data/train --scenes 6 --steps 6

Both forms compute the same function with the same parameters
(``tests/test_point_segmentation.py`` checks values and gradients), so this prints what the
cheaper form saves: seconds per training step (``TrainConfig.scenes_per_step`` scenes,
AdamW, deterministic algorithms on, as ``train`` runs them) and the ratio. A third row
times the shipped form with torch's deterministic default of filling every new tensor with
NaN, which ``training.engine.deterministic`` turns off (the same parameters either way,
``tests/test_training_engine.py``). A fourth row runs the shipped form's steps through
``torch.compile`` as ``train`` does (``training.compiled``; the same computation to rounding,
``tests/test_training_engine.py``). The first step of each form warms up and is not counted
(for the compiled form it is the compile, about a minute). Inference is not timed: without gradients the
block takes the textbook form itself.
"""

from __future__ import annotations

import numpy as np
import torch
from step_timing import seconds_per_step, step_arguments

from clutter_shape.dataset.cloud import load_samples
from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation import pointnet
from clutter_shape.segmentation.config import PointSegConfig, TrainConfig
from clutter_shape.segmentation.train import _batch, _Prepared, point_losses
from clutter_shape.training.compiled import for_training
from clutter_shape.training.engine import deterministic


def textbook_forward(self, features, points, neighbours, scale):
    """LocalAggregation.forward written as the block's docstring defines it."""
    n, k = neighbours.shape
    relative = (points[neighbours] - points[:, None, :]) / scale
    edges = self.edge(torch.cat([features[neighbours], relative], dim=-1))
    edges = torch.relu(self.edge_norm(edges.reshape(n * k, -1))).reshape(n, k, -1)
    return torch.relu(self.out_norm(self.out(edges.amax(dim=1))) + self.skip(features))


def time_form(
    items: list[_Prepared], config: PointSegConfig, train: TrainConfig, steps: int, compile: bool = False
) -> float:
    """Seconds per training step with the block's current forward, compiled or eager."""
    torch.manual_seed(0)
    network = pointnet.PointSegNet(config.network, len(CATEGORY_NAMES)).train()
    stepping, compiled = for_training(network, compile, "cpu", print)
    if compile and not compiled:
        raise SystemExit("torch.compile does not work here: nothing to compare")
    optimizer = torch.optim.AdamW(network.parameters(), train.learning_rate)
    rng, per_step = np.random.default_rng(0), train.scenes_per_step

    def prepare(step: int):
        start = (step * per_step) % max(1, len(items) - per_step + 1)
        return _batch(items[start : start + per_step], rng, train.stretch_range)

    def loss(batch) -> torch.Tensor:
        features, hierarchy, semantic, offsets = batch
        outputs = stepping(torch.from_numpy(features), pointnet.hierarchy_tensors(hierarchy, "cpu"))
        terms = point_losses(outputs, torch.from_numpy(semantic), torch.from_numpy(offsets), train.offset_weight)
        return terms["total"]

    return seconds_per_step(steps, prepare, loss, optimizer)


def main() -> None:
    args = step_arguments(__doc__.splitlines()[0], scenes=6)
    config, train = PointSegConfig(), TrainConfig()
    items = [_Prepared(s, config) for s in load_samples(scene_dirs(args.split)[: args.scenes])]
    points = np.mean([len(i.sample.points) for i in items])
    print(f"{len(items)} scenes of {args.split} ({points:.0f} points on average), {train.scenes_per_step} per step")
    current = pointnet.LocalAggregation.forward
    seconds = {}
    forms = (
        ("textbook (concatenate, amax)", textbook_forward, False, False),
        ("shipped, NaN fill of new tensors", current, True, False),
        ("shipped (project, max), eager", current, False, False),
        ("shipped, compiled, as train", current, False, True),
    )
    for name, forward, fill, compile in forms:
        pointnet.LocalAggregation.forward = forward
        with deterministic():  # as train runs it; the second row puts back torch's default fill
            torch.utils.deterministic.fill_uninitialized_memory = fill
            seconds[name] = time_form(items, config, train, args.steps, compile)
        print(f"{name:34s} {seconds[name]:.3f} s per training step")
    pointnet.LocalAggregation.forward = current
    textbook, filled, eager, compiled = seconds.values()
    print(f"eager shipped / textbook: {eager / textbook:.2f}x the time")
    print(f"without / with the NaN fill: {eager / filled:.2f}x the time")
    print(f"compiled / eager: {compiled / eager:.2f}x the time")


if __name__ == "__main__":
    main()
