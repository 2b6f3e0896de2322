"""Batch normalisation over the global batch of a data-parallel run, on the CPU as on GPUs.

Left alone, each rank's batch norm normalises over its share of the batch, so a DDP step is
not a single process's step: on the shape regressor (two ranks, half-batches of 16) runs
came out 2 mm^2 of validation chamfer distance worse than one process's (docs/training.md).
PyTorch's ``SyncBatchNorm`` runs on GPUs only. ``GlobalBatchNorm`` all-reduces each
channel's sum, sum of squares and count (in float64, so that the variance of a large batch
does not cancel away) with torch's functional ``all_reduce``, whose backward all-reduces
the gradients: forward and backward are those of one process normalising the whole batch.
Its parameters and buffers are BatchNorm's, under BatchNorm's names, so checkpoints and
model files do not change.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import nn
from torch.distributed import _functional_collectives as collectives
from torch.nn.modules.batchnorm import _BatchNorm


class GlobalBatchNorm(_BatchNorm):
    """BatchNorm1d/2d/3d whose training statistics are the whole global batch's (outside a
    process group, and in eval mode, plain batch norm)."""

    def _check_input_dim(self, input: torch.Tensor) -> None:
        if input.dim() < 2:
            raise ValueError(f"expected an input of 2 or more dimensions, got {input.dim()}")

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        if not self.training or not (dist.is_available() and dist.is_initialized()):
            return super().forward(input)
        channels = input.shape[1]
        dims = [0, *range(2, input.dim())]
        wide = input.double()
        local = torch.cat([wide.sum(dims), wide.square().sum(dims), wide.new_tensor([input.numel() / channels])])
        total = collectives.all_reduce(local, "sum", dist.group.WORLD)
        count = total[-1]
        mean = total[:channels] / count
        variance = (total[channels : 2 * channels] / count - mean.square()).clamp_min(0.0)
        if self.track_running_stats:
            self._track(mean.detach(), variance.detach() * count.detach() / (count.detach() - 1).clamp_min(1.0))
        shape = (1, channels) + (1,) * (input.dim() - 2)
        scale = torch.rsqrt(variance + self.eps).to(input.dtype).view(shape)
        output = (input - mean.to(input.dtype).view(shape)) * scale
        if self.affine:
            output = output * self.weight.view(shape) + self.bias.view(shape)
        return output

    @torch.no_grad()
    def _track(self, mean: torch.Tensor, unbiased_variance: torch.Tensor) -> None:
        """BatchNorm's running statistics (the unbiased variance, as torch keeps it)."""
        self.num_batches_tracked.add_(1)
        momentum = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
        self.running_mean.mul_(1 - momentum).add_(momentum * mean.to(self.running_mean.dtype))
        self.running_var.mul_(1 - momentum).add_(momentum * unbiased_variance.to(self.running_var.dtype))


def globalise_batch_norms(module: nn.Module) -> nn.Module:
    """Every batch norm inside ``module`` made a ``GlobalBatchNorm`` in place, sharing the
    old one's parameters and buffers (an optimiser built on them keeps working)."""
    for name, child in module.named_children():
        if isinstance(child, _BatchNorm) and not isinstance(child, GlobalBatchNorm):
            setattr(module, name, _global_copy(child))
        else:
            globalise_batch_norms(child)
    return module


def _global_copy(norm: _BatchNorm) -> GlobalBatchNorm:
    shared = GlobalBatchNorm(norm.num_features, norm.eps, norm.momentum, affine=False, track_running_stats=False)
    shared.affine, shared.track_running_stats = norm.affine, norm.track_running_stats
    for name in ("weight", "bias"):
        shared.register_parameter(name, getattr(norm, name))
    for name in ("running_mean", "running_var", "num_batches_tracked"):
        shared.register_buffer(name, getattr(norm, name))
    shared.train(norm.training)
    return shared
