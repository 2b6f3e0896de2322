"""Data-parallel training with PyTorch DistributedDataParallel, under ``torchrun``.

``train ... --ddp`` run by ``torchrun --nproc-per-node N`` (on one machine or several)
starts one process per rank; ``start`` joins them in a process group (gloo on the CPU,
NCCL on GPUs, one GPU a rank). The engine (``training.engine``) then trains every epoch
stage data-parallel whenever a process group is up:

- every rank draws the same epoch order and global batches as a single process would, and
  takes its share of each batch (``share``: ``batch[rank::world]``);
- DDP averages the gradients over the ranks; each rank's loss is weighted by the share of
  the batch it holds, so the averaged gradient is the single process's gradient of the
  whole batch (exactly, for a loss that is a mean over examples; the augmentation draws
  differ, which is what "within noise" covers);
- batch norms normalise over the global batch (``global_norm``), and ranks other than 0
  draw augmentations of their own (``streams``);
- rank 0 alone validates, writes checkpoints and models, tunes, prints and runs the
  one-shot stages; the other ranks leave once the last epoch stage is trained
  (``WorkerFinished``), and torchrun waits for rank 0.

A checkpoint is read by every rank on resume (the output folder must be one every node
sees, as the dataset is), and a run can resume with another number of ranks: the global
batches are the same.
"""

from __future__ import annotations

import contextlib
import datetime
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

from clutter_shape.errors import ClutterShapeError

TORCHRUN_VARIABLES = ("RANK", "LOCAL_RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
"""What torchrun puts in each rank's environment."""


@dataclass(frozen=True)
class DistributedConfig:
    timeout_minutes: float = 180.0
    """How long a rank waits for the others at a collective: the other ranks wait for rank 0
    while it trains a one-shot stage before the epochs (the point refiner) or validates."""


class WorkerFinished(Exception):
    """Raised by ``fit`` on a rank other than 0 once its share of the training is done:
    rank 0 finishes the run (tuning, the model file, the report) alone."""


@dataclass(frozen=True)
class Parallel:
    """This process's place among the ranks of a data-parallel run."""

    rank: int
    world: int

    @property
    def main(self) -> bool:
        return self.rank == 0

    def share(self, indices: np.ndarray) -> tuple[np.ndarray, float]:
        """This rank's examples of a global batch, and the weight of its loss: ``world``
        times its share of the batch, so that DDP's mean over ranks is the batch's mean.
        A rank left without an example (a last batch smaller than the world) steps on the
        batch's first with weight 0: every rank must take part in every step."""
        mine = indices[self.rank :: self.world]
        if len(mine) == 0:
            return indices[:1], 0.0
        return mine, self.world * len(mine) / len(indices)

    def streams(self, seed: int, epoch: int) -> tuple[np.random.Generator, torch.Generator]:
        """The random streams of this rank's share of an epoch's batches: its own, so that
        two ranks do not give their examples the same augmentations pairwise."""
        state = np.random.SeedSequence([seed, epoch, self.rank])
        return np.random.default_rng(state), torch.Generator().manual_seed(int(state.generate_state(1)[0]))

    def mean(self, values: dict[str, float], weight: float) -> dict[str, float]:
        """Logged values of a step over the whole batch (each rank's weighted by its share)."""
        stacked = torch.tensor([weight * v for v in values.values()], dtype=torch.float64)
        if dist.get_backend() == dist.Backend.NCCL:
            stacked = stacked.cuda()
        dist.all_reduce(stacked)
        return dict(zip(values, (stacked.cpu() / self.world).tolist(), strict=True))

    def wrap(self, network: torch.nn.Module, device: str) -> torch.nn.Module:
        """``network`` in DDP (its parameters broadcast from rank 0, so every rank starts
        from rank 0's weights, a resumed run's included)."""
        from torch.nn.parallel import DistributedDataParallel

        on_gpu = torch.device(device).type == "cuda"
        return DistributedDataParallel(network, device_ids=[torch.cuda.current_device()] if on_gpu else None)


@contextlib.contextmanager
def compiling_whole(enabled: bool) -> Iterator[None]:
    """Around compiled steps in DDP: Dynamo compiles the forward as one graph instead of
    splitting it at DDP's gradient buckets (its DDP optimiser fails on the point network's
    symbolic sizes here, and on the CPU there is no communication to overlap); DDP's hooks
    still reduce the gradients after the backward."""
    if not enabled:
        yield
        return
    import torch._dynamo

    with torch._dynamo.config.patch(optimize_ddp=False):
        yield


def current() -> Parallel | None:
    """The running data-parallel group's view of this process, or None outside one."""
    if not (dist.is_available() and dist.is_initialized()):
        return None
    return Parallel(dist.get_rank(), dist.get_world_size())


def is_main() -> bool:
    """Whether this process reports and writes: rank 0, or a process training alone."""
    parallel = current()
    return parallel is None or parallel.main


def start(device: str, config: DistributedConfig | None = None) -> Parallel:
    """Join the process group that torchrun set up in the environment: gloo for ``cpu``,
    NCCL for ``cuda`` (rank ``LOCAL_RANK`` of a machine on its GPU ``LOCAL_RANK``, which
    "cuda" then names). One-line errors outside torchrun and for a GPU named by index."""
    config = config or DistributedConfig()
    missing = [name for name in TORCHRUN_VARIABLES if name not in os.environ]
    if missing:
        raise ClutterShapeError(
            f"--ddp runs under torchrun (no {', '.join(missing)} in the environment): "
            "torchrun --nproc-per-node N -m clutter_shape.cli.main train ... --ddp"
        )
    kind = torch.device(device).type
    if kind == "cuda":
        if torch.device(device).index is not None:
            raise ClutterShapeError(f"--ddp gives rank r of a machine GPU r: name --device cuda, not {device}")
        local = int(os.environ["LOCAL_RANK"])
        if local >= torch.cuda.device_count():
            count = torch.cuda.device_count()
            raise ClutterShapeError(f"--ddp: local rank {local} has no GPU of its own ({count} on this machine)")
        torch.cuda.set_device(local)
    backend = "nccl" if kind == "cuda" else "gloo"
    dist.init_process_group(backend, timeout=datetime.timedelta(minutes=config.timeout_minutes))
    return Parallel(dist.get_rank(), dist.get_world_size())


def stop() -> None:
    """Leave the process group (at the end of a run, also after an error)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
