"""Time of a training step of the RGB branch's 2D network as it is (channels-last layout,
the batched box-cropped mask loss) against the plain forms (contiguous layout, the mask
loss one instance crop at a time), on real training views.

    python benchmarks/rgb_step.py data/train --scenes 8 --steps 8

Both forms compute the same loss with the same parameters (``tests/test_rgb_segmentation.py``
checks the mask loss's values and gradients against the crop loop), so this prints what
the shipped forms save: seconds per training step (``ImageTrainConfig.batch_size`` views
with augmentation, targets, forward, backward and the AdamW step, deterministic
algorithms on, as ``train`` runs them) and the ratios. The first step of each form warms
up and is not counted.
"""

from __future__ import annotations

import numpy as np
import torch
from step_timing import seconds_per_step, step_arguments
from torch.nn import functional as F

from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb import targets as rgb_targets
from clutter_shape.segmentation.rgb.config import ImageTrainConfig, RGBSegConfig
from clutter_shape.segmentation.rgb.data import load_view_images, network_input
from clutter_shape.segmentation.rgb.network import ImageInstanceNet, assemble_masks
from clutter_shape.segmentation.rgb.train import augment
from clutter_shape.training.engine import deterministic


def crop_loop_mask_loss(prototypes: torch.Tensor, coefficients: torch.Tensor, targets) -> torch.Tensor:
    """The mask loss written one instance at a time: its mask assembled on its crop."""
    terms = []
    for i in range(len(targets.batch)):
        y0, y1, x0, x1 = (int(v) for v in targets.crops[i])
        logits = assemble_masks(prototypes[targets.batch[i], :, y0:y1, x0:x1], coefficients[i : i + 1])[0]
        truth = targets.masks[i, y0:y1, x0:x1].to(logits.device).float()
        terms.append(F.binary_cross_entropy_with_logits(logits, truth))
    return torch.stack(terms).mean()


def time_form(views, config: RGBSegConfig, train: ImageTrainConfig, steps: int, channels_last: bool) -> float:
    """Seconds per training step with the given layout and the mask loss now installed."""
    torch.manual_seed(0)
    network = ImageInstanceNet(config.network, len(CATEGORY_NAMES)).train()
    if not channels_last:
        network.memory_format = torch.contiguous_format
        network.to(memory_format=torch.contiguous_format)
    optimizer = torch.optim.AdamW(network.parameters(), train.learning_rate)
    rng = np.random.default_rng(0)

    def loss(_) -> torch.Tensor:  # augmentation and targets are part of the step here
        chosen = [augment(views[i], rng, train) for i in rng.integers(len(views), size=train.batch_size)]
        targets = rgb_targets.build_targets(chosen, len(CATEGORY_NAMES), train.min_pixels)
        outputs = network(network_input(chosen, config.network))
        return rgb_targets.losses(outputs, targets, train.mask_weight, train.size_weight)["total"]

    return seconds_per_step(steps, lambda step: None, loss, optimizer)


def main() -> None:
    args = step_arguments(__doc__.splitlines()[0], scenes=8)
    config, train = RGBSegConfig(), ImageTrainConfig()
    views = load_view_images(scene_dirs(args.split)[: args.scenes], config.network, progress=False)
    print(f"{len(views)} views of {args.split}, {train.batch_size} per step, {torch.get_num_threads()} threads")
    batched = rgb_targets.box_cropped_mask_loss
    seconds = {}
    forms = (
        ("plain (contiguous, crop loop)", False, crop_loop_mask_loss),
        ("contiguous, batched mask loss", False, batched),
        ("shipped (channels-last, batched)", True, batched),
    )
    for name, channels_last, mask_loss in forms:
        rgb_targets.box_cropped_mask_loss = mask_loss
        with deterministic():  # as train runs it
            seconds[name] = time_form(views, config, train, args.steps, channels_last)
        print(f"{name:34s} {seconds[name]:.3f} s per training step")
    rgb_targets.box_cropped_mask_loss = batched
    plain, loss_only, shipped = seconds.values()
    print(f"batched mask loss / crop loop: {loss_only / plain:.2f}x the time")
    print(f"shipped / plain: {shipped / plain:.2f}x the time")


if __name__ == "__main__":
    main()
