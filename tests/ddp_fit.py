"""A tiny fit for tests/test_distributed.py, run alone (``python ddp_fit.py OUT``) or by
torchrun on several ranks (``... OUT --ddp``), with ``--compile`` through torch.compile:
rank 0 (or the lone process) writes the trained weights and history to OUT.result.
``--stop-at-epoch E`` exits with status 3 at epoch E's first step (counted from 0)."""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from clutter_shape.training import Batch, Epochs, Run, distributed, fit


@dataclass
class Train:
    epochs: int = 3
    seed: int = 5
    device: str = "cpu"


class MeanSquares:
    """Regression with a loss that is a mean over the batch's examples and a batch norm (after
    a layer without bias, as the networks have it: a bias there gets no gradient, and Adam
    makes steps of its rounding noise), so
    data-parallel steps equal single-process ones to rounding; 43 examples in batches of 8
    leave a last batch of 3, which two ranks share unequally."""

    def __init__(self, stop_at_epoch: int | None = None) -> None:
        self.stop_at_epoch = stop_at_epoch
        data = np.random.default_rng(0)
        self.x = torch.from_numpy(data.normal(size=(43, 3)).astype(np.float32))
        self.y = torch.tanh(self.x @ torch.tensor([1.0, -2.0, 0.5])) + 0.3

    def examples(self) -> int:
        return len(self.x)

    def build(self) -> torch.nn.Module:
        layers = [torch.nn.Linear(3, 16, bias=False), torch.nn.BatchNorm1d(16), torch.nn.Tanh(), torch.nn.Linear(16, 1)]
        return torch.nn.Sequential(*layers)

    def loss(self, network: torch.nn.Module, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        if batch.epoch == self.stop_at_epoch:  # as a killed run: the checkpoint of the epoch before
            raise SystemExit(3)
        loss = (network(self.x[batch.indices]).squeeze(1) - self.y[batch.indices]).square().mean()
        return loss, {"mse": float(loss.detach())}

    def validate(self, network: torch.nn.Module) -> dict[str, float]:
        return {"val_mse": float((network(self.x).squeeze(1) - self.y).square().mean())}

    def summary(self, record: dict) -> str:
        return f"mse {record['mse']:.4f}"


def main(out: Path, ddp: bool, compile: bool = False, stop_at_epoch: int | None = None) -> None:
    train = Train()
    if ddp:
        distributed.start(train.device)
    try:
        run = Run(out.parent, out, train, [], [], progress=False, settings={"train": asdict(train)})
        result = fit(run, [Epochs("net", MeanSquares(stop_at_epoch), train.epochs, 8, 0.05, 1e-4, compile=compile)])
    except distributed.WorkerFinished:
        return
    finally:
        distributed.stop()
    trained = result.trained["net"]
    torch.save({"weights": trained.network.state_dict(), "history": trained.history}, out.with_suffix(".result"))


if __name__ == "__main__":
    flags = sys.argv[2:]
    stop = int(flags[flags.index("--stop-at-epoch") + 1]) if "--stop-at-epoch" in flags else None
    main(Path(sys.argv[1]), "--ddp" in flags, "--compile" in flags, stop)
