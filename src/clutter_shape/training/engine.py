"""One training engine for every learned stage (see docs/training.md).

A trainer opens a ``Run`` (device check, train/val split, settings, seed), loads its data,
and hands ``fit`` its stages in order:

- ``Epochs``: a network trained in epochs by AdamW with a one-cycle schedule, through the
  per-model ``EpochHooks`` (build the network, the loss of a batch of examples, validate,
  describe an epoch). After every epoch the engine validates, prints a line and rewrites the
  checkpoint beside the model file.
- ``Once``: work done once (a refiner trained before the backbone, the tuning of settings
  after the network). With ``restore`` its result is kept in the checkpoint and a resumed run
  restores it instead of redoing it; without, it reruns every time.

A rerun with the same settings resumes from the checkpoint; the elapsed time adds up over
the runs. The engine owns the device, the epoch's example order and batching, the optimiser
step and the checkpoint; under a process group (``train --ddp`` by torchrun) it trains the
epoch stages data-parallel (``training.distributed``): each rank steps on its share of every
batch, rank 0 alone validates, runs the one-shot stages, writes and prints.
"""

from __future__ import annotations

import contextlib
import json
import operator
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm import tqdm

from clutter_shape.dataset.reader import some_scenes, train_val_scenes, val_scenes
from clutter_shape.errors import ClutterShapeError
from clutter_shape.torch_io import check_device
from clutter_shape.training import distributed
from clutter_shape.training.checkpoint import checkpoint_path, read_checkpoint, refuse_resume, write_checkpoint
from clutter_shape.training.compiled import for_training
from clutter_shape.training.global_norm import globalise_batch_norms


@contextlib.contextmanager
def deterministic() -> Iterator[None]:
    """Scatter-style backward passes (neighbour gathers, max-pooling) otherwise add in a
    thread-dependent order, and a seed would give a close but not identical model.

    Deterministic mode also fills every new tensor with NaN by default, a guard against
    reading uninitialised memory that no op here does: in a point training step that was
    about 1500 fills and 12% of the time (``benchmarks/point_step.py``), for the same
    parameters bit for bit, so the fill is off while training."""
    before = torch.are_deterministic_algorithms_enabled()
    fill_before = torch.utils.deterministic.fill_uninitialized_memory
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.utils.deterministic.fill_uninitialized_memory = False
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before)
        torch.utils.deterministic.fill_uninitialized_memory = fill_before


def one_cycle(
    network: torch.nn.Module, learning_rate: float, weight_decay: float, total_steps: int
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.OneCycleLR]:
    """AdamW with a one-cycle schedule (10% warm-up), as every stage trains."""
    optimizer = torch.optim.AdamW(network.parameters(), lr=learning_rate, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=learning_rate, total_steps=total_steps, pct_start=0.1
    )
    return optimizer, scheduler


@dataclass
class Run:
    """One training run: where it reads and writes, its split, seed, device and settings."""

    dataset: Path
    out: Path
    train: Any
    """The trainer's settings dataclass (epochs, seed, device, max_train_scenes, val_scenes, ...)."""
    train_dirs: list[Path]
    val_dirs: list[Path]
    progress: bool = True
    settings: dict = field(default_factory=dict)
    """What a checkpoint must match to be resumed (trainers add their model settings)."""
    same_run: Callable[[dict, dict], bool] = operator.eq
    """Whether a checkpoint's settings continue this run's."""
    started: float = field(default_factory=time.perf_counter)
    tune_dirs: list[list[Path]] = field(default_factory=list)
    """The validation sets that tuning stages score: ``val_dirs`` first, then the val split of
    every ``tune_also`` dataset (the same scenes under another sensor, say), so that tuned
    settings hold across them. Epoch validation uses ``val_dirs`` alone."""

    @classmethod
    def open(cls, dataset: Path, out: Path, train: Any, progress: bool = True, tune_also: Sequence[Path] = ()) -> Run:
        """Check the device and pick the split (``train.max_train_scenes``, ``train.val_scenes``)."""
        check_device(train.device)
        progress = progress and distributed.is_main()
        train_dirs, val_dirs = train_val_scenes(dataset, train.max_train_scenes, train.val_scenes)
        tune_dirs = [val_dirs] + [val_scenes(Path(other), train.val_scenes) for other in tune_also]
        settings = {"train": asdict(train), "scenes": [d.name for d in train_dirs]}
        return cls(Path(dataset), Path(out), train, train_dirs, val_dirs, progress, settings, tune_dirs=tune_dirs)

    def more_scenes(
        self, option: str, others: Sequence[Path], settings: dict, key: str
    ) -> tuple[list[list[Path]], list[dict]]:
        """The first ``train.max_train_scenes`` scenes of each ``OTHER/train`` that a stage
        learns from besides the training dataset (``--refine-also``, ``--name-also``: more
        instances), and their record ``{"dataset", "scenes"}``, also put into the stage's
        ``settings`` under ``key`` when there are any (absent otherwise, so a stage kept in a
        checkpoint written before the option is still kept). Naming the training dataset
        itself is a one-line error."""
        if any(Path(other).resolve() == self.dataset.resolve() for other in others):
            raise ClutterShapeError(f"{option}: {self.dataset} is the training dataset; name another (more instances)")
        dirs = [some_scenes(Path(other), "train", self.train.max_train_scenes) for other in others]
        records = [{"dataset": str(other), "scenes": len(d)} for other, d in zip(others, dirs, strict=True)]
        if records:
            settings[key] = records
        return dirs, records

    @property
    def device(self) -> str:
        return self.train.device

    @property
    def seed(self) -> int:
        return self.train.seed

    @property
    def checkpoint(self) -> Path:
        return checkpoint_path(self.out)

    def say(self, text: str) -> None:
        if self.progress:
            tqdm.write(text)


@dataclass
class Batch:
    """The examples of one optimiser step, with the epoch's random streams (seeded by the
    seed and the epoch, so a resumed epoch draws the same augmentations)."""

    epoch: int
    indices: np.ndarray
    rng: np.random.Generator
    generator: torch.Generator


class EpochHooks(Protocol):
    """What a model supplies to be trained in epochs."""

    def examples(self) -> int:
        """How many training examples an epoch goes through."""

    def build(self) -> torch.nn.Module:
        """A fresh network (torch is seeded just before; the engine moves it to the device)."""

    def loss(self, network: torch.nn.Module, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss to minimise on ``batch.indices``, and the values to log (averaged over the
        epoch into its history record; the first one shows on the progress bar)."""

    def validate(self, network: torch.nn.Module) -> dict[str, float]:
        """Validation metrics after an epoch (the network is in eval mode, without gradients)."""

    def summary(self, record: dict) -> str:
        """The epoch's printed line after "epoch N: ", from its history record."""


@dataclass
class Epochs:
    """A stage trained in epochs (AdamW, one-cycle schedule with 10% warm-up)."""

    name: str
    hooks: EpochHooks
    epochs: int
    batch_size: int
    learning_rate: float
    weight_decay: float
    validate_every: int = 1
    """Validate after every this many epochs, and always after the last (0: the last alone).
    An epoch without validation has only its losses in the history."""
    compile: bool = False
    """Run the training steps through ``torch.compile`` (``training.compiled``; eager where
    the compiler does not work here)."""

    def steps(self) -> int:
        """Optimiser steps an epoch takes (the last batch may be short)."""
        return int(np.ceil(self.hooks.examples() / self.batch_size))


@dataclass
class Once:
    """A stage run once. ``run`` returns its state (tensors and JSON-able values); with
    ``restore`` that state is kept in the checkpoint and restored on resume instead of rerun,
    as long as it was made with the same ``settings`` (a changed refiner retrains, say,
    while the stages after it that the run's settings cover are kept)."""

    name: str
    run: Callable[[Fit], dict]
    restore: Callable[[dict], None] | None = None
    settings: dict | None = None


@dataclass
class Trained:
    """What an epoch stage left: its network (eval mode), history and last validation."""

    network: torch.nn.Module
    history: list[dict]
    metrics: dict[str, float]
    resumed_after_epoch: int
    """Epochs done by earlier runs (0: all trained in this one)."""
    compiled: bool = False
    """Whether training steps of this stage went through ``torch.compile`` (in this run or
    in one it resumes)."""


@dataclass
class Fit:
    """The outcome of ``fit``: the trained stages and the results of the one-shot stages."""

    run: Run
    trained: dict[str, Trained] = field(default_factory=dict)
    results: dict[str, dict] = field(default_factory=dict)
    earlier_seconds: float = 0.0

    @property
    def seconds(self) -> float:
        """Training time so far, the runs this one resumes included."""
        return self.earlier_seconds + time.perf_counter() - self.run.started

    def record(self, stage: str, **extra: object) -> dict:
        """The training record written into the model file: split, settings, ``stage``'s
        history, time, and the trainer's ``extra`` entries."""
        run, trained = self.run, self.trained[stage]
        return {
            "dataset": str(run.dataset),
            "train_scenes": len(run.train_dirs),
            "val_scenes": len(run.val_dirs),
            "settings": asdict(run.train),
            "history": trained.history,
            **extra,
            "seconds": self.seconds,
            "resumed_after_epoch": trained.resumed_after_epoch,
            "compiled": trained.compiled,
        }


def fit(run: Run, stages: Sequence[Epochs | Once]) -> Fit:
    """Run ``stages`` in order with deterministic torch algorithms, resuming from the checkpoint.
    In a data-parallel run, a rank other than 0 trains the epoch stages alone and then raises
    ``distributed.WorkerFinished``."""
    main = distributed.is_main()
    with deterministic():
        saved = read_checkpoint(run.checkpoint, run.settings, run.same_run)
        done = dict(saved.get("stages", {}))
        result = Fit(run, earlier_seconds=float(saved.get("seconds", 0.0)))
        torch.manual_seed(run.seed)
        for stage in stages:
            if isinstance(stage, Epochs):
                result.trained[stage.name] = _epochs(run, stage, done, result)
            elif main:
                _once(run, stage, done, result)
    if not main:
        raise distributed.WorkerFinished
    return result


def _save(run: Run, done: dict, result: Fit) -> None:
    if distributed.is_main():
        write_checkpoint(run.checkpoint, run.settings, done, result.seconds)


def _once(run: Run, stage: Once, done: dict, result: Fit) -> None:
    kept, settings = done.get(stage.name), json.loads(json.dumps(stage.settings))  # tuples as lists
    if stage.restore is not None and kept is not None:
        if kept.get("settings") == settings:
            try:
                stage.restore(kept)
            except (KeyError, TypeError, ValueError, RuntimeError) as exc:
                raise refuse_resume(run.checkpoint, exc) from None
            result.results[stage.name] = kept
            return
        run.say(f"the {stage.name}'s settings changed since {run.checkpoint}: running it again")
    state = {**stage.run(result), "settings": settings}
    result.results[stage.name] = state
    if stage.restore is not None:
        done[stage.name] = state
        _save(run, done, result)


def _epochs(run: Run, stage: Epochs, done: dict, result: Fit) -> Trained:
    hooks = stage.hooks
    torch.manual_seed(run.seed)
    network = hooks.build().to(run.device)
    parallel = distributed.current()
    if parallel is not None:  # batch statistics over the global batch, as one process has them
        globalise_batch_norms(network)
    optimizer, scheduler = one_cycle(network, stage.learning_rate, stage.weight_decay, stage.epochs * stage.steps())
    history: list[dict] = []
    metrics: dict[str, float] = {}
    first, earlier_compiled = 0, False
    if stage.name in done:
        state = done[stage.name]
        try:
            network.load_state_dict(state["network"])
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            torch.set_rng_state(state["torch_rng"])
            history, metrics, first = list(state["history"]), dict(state["metrics"]), int(state["epoch"])
            earlier_compiled = bool(state.get("compiled", False))
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise refuse_resume(run.checkpoint, exc) from None
        run.say(f"resuming from {run.checkpoint} after epoch {first} of {stage.name}")

    network.train()
    stepping, compiled = for_training(network, stage.compile and first < stage.epochs, run.device, run.say)
    if parallel is not None:
        stepping = parallel.wrap(stepping, run.device)
    whole_graph = distributed.compiling_whole(compiled and parallel is not None)
    compiled = compiled or earlier_compiled
    main = distributed.is_main()
    with whole_graph:
        for epoch in range(first, stage.epochs):
            logs = _train_epoch(run, stage, stepping, optimizer, scheduler, epoch, parallel)
            validated = {}
            if _validates(stage, epoch + 1) and main:
                network.eval()
                with torch.no_grad():
                    metrics = validated = hooks.validate(network)
                network.train()
            record = {"epoch": epoch + 1, **{k: float(np.mean([v[k] for v in logs])) for k in logs[0]}, **validated}
            history.append(record)
            if main:  # another rank's record has no validation to describe
                run.say(f"epoch {epoch + 1}: {hooks.summary(record)}")
            done[stage.name] = {
                "network": network.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "history": history,
                "metrics": metrics,
                "epoch": epoch + 1,
                "compiled": compiled,
            }
            _save(run, done, result)
    return Trained(network.eval(), history, metrics, first, compiled)


def _train_epoch(
    run: Run,
    stage: Epochs,
    stepping: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    epoch: int,
    parallel: distributed.Parallel | None,
) -> list[dict[str, float]]:
    """One epoch's optimiser steps, in the order the seed and the epoch draw (the same on
    every rank; rank 0's augmentation draws are a single process's, the other ranks draw
    their own); the logged values of each step."""
    rng = np.random.default_rng([run.seed, epoch])
    generator = torch.Generator().manual_seed(run.seed * 1000 + epoch)
    order = rng.permutation(stage.hooks.examples())
    if parallel is not None and not parallel.main:  # draws of its own, not rank 0's again
        rng, generator = parallel.streams(run.seed, epoch)
    logs = []
    bar = tqdm(range(stage.steps()), desc=f"epoch {epoch + 1}/{stage.epochs}", unit="step", disable=not run.progress)
    for step in bar:
        indices = order[step * stage.batch_size : (step + 1) * stage.batch_size]
        loss, values = _loss(stage.hooks, stepping, Batch(epoch, indices, rng, generator), parallel)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        logs.append(values)
        name, value = next(iter(values.items()))
        bar.set_postfix_str(f"{name} {value:.3f}")
    return logs


def _loss(
    hooks: EpochHooks, stepping: torch.nn.Module, batch: Batch, parallel: distributed.Parallel | None
) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of a global batch to step on, and its logged values: in a data-parallel run,
    of this rank's share, weighted so that DDP's mean over ranks is the whole batch's."""
    if parallel is None:
        return hooks.loss(stepping, batch)
    mine, weight = parallel.share(batch.indices)
    loss, values = hooks.loss(stepping, replace(batch, indices=mine))
    return loss * weight, parallel.mean(values, weight)


def _validates(stage: Epochs, epoch: int) -> bool:
    """Whether ``stage`` validates after ``epoch`` (counted from 1)."""
    every = stage.validate_every
    return epoch == stage.epochs or (every > 0 and epoch % every == 0)
