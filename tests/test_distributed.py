"""Data-parallel training (``train --ddp`` under torchrun, ``training.distributed``) on two
CPU processes with gloo: the same steps as one process, one writer, one report."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from clutter_shape.training.distributed import Parallel

FIT = Path(__file__).with_name("ddp_fit.py")
TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2"]


def _run(command: list, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # two processes on the machine's cores
    return subprocess.run(list(map(str, command)), capture_output=True, text=True, env=env, timeout=600, **kwargs)


def _same_weights(alone: Path, parallel: Path) -> tuple[dict, dict]:
    """The two fits' results, after checking that both trained three epochs to the same
    weights (to float rounding)."""
    a = torch.load(alone / "net.result", weights_only=True)
    b = torch.load(parallel / "net.result", weights_only=True)
    for name, weight in a["weights"].items():
        assert torch.allclose(weight.float(), b["weights"][name].float(), atol=1e-6), name
    assert [h["epoch"] for h in b["history"]] == [1, 2, 3]
    return a, b


@pytest.mark.parametrize("world", [1, 2, 3])
@pytest.mark.parametrize("size", [1, 2, 5, 8])
def test_the_weighted_shares_of_a_batch_average_to_its_mean(world, size):
    indices = np.arange(10, 10 + size)
    values = np.random.default_rng(size).normal(size=20)
    shares = [Parallel(rank, world).share(indices) for rank in range(world)]
    given = [mine for mine, weight in shares if weight > 0]
    assert sorted(np.concatenate(given).tolist()) == indices.tolist()  # each example on one rank
    mean_over_ranks = sum(weight * values[mine].mean() for mine, weight in shares) / world
    assert mean_over_ranks == pytest.approx(values[indices].mean(), rel=1e-12)


@pytest.mark.parametrize("compiled", [False, True], ids=["eager", "compiled"])
def test_two_processes_train_the_weights_of_one(compiled, tmp_path):
    """DDP's averaged gradients of the weighted shares, through a batch norm over the global
    batch, are the single process's gradients of the whole batch: three epochs (a last
    batch shared 2 to 1 included) end at the same weights to float rounding. Rank 1 writes
    nothing."""
    flags = ["--compile"] if compiled else []
    alone = _run([sys.executable, FIT, tmp_path / "alone" / "net.pt", *flags])
    assert alone.returncode == 0, alone.stderr
    parallel = _run([*TORCHRUN, FIT, tmp_path / "ddp" / "net.pt", "--ddp", *flags])
    assert parallel.returncode == 0, parallel.stderr
    a, b = _same_weights(tmp_path / "alone", tmp_path / "ddp")
    for x, y in zip(a["history"], b["history"], strict=True):  # logged over the whole batch
        assert x == pytest.approx(y, rel=1e-5)
    assert sorted(p.name for p in (tmp_path / "ddp").iterdir()) == ["net.pt.checkpoint", "net.result"]


def test_a_stopped_ddp_run_resumes_alone_to_the_weights_of_one_process(tmp_path):
    """The global batches do not depend on the number of ranks: two processes stopped in
    epoch 2 leave the checkpoint of epoch 1, which one process finishes."""
    alone = _run([sys.executable, FIT, tmp_path / "alone" / "net.pt"])
    assert alone.returncode == 0, alone.stderr
    stopped = _run([*TORCHRUN, FIT, tmp_path / "ddp" / "net.pt", "--ddp", "--stop-at-epoch", "1"])
    assert stopped.returncode != 0 and not (tmp_path / "ddp" / "net.result").exists()
    resumed = _run([sys.executable, FIT, tmp_path / "ddp" / "net.pt"])
    assert resumed.returncode == 0, resumed.stderr
    _same_weights(tmp_path / "alone", tmp_path / "ddp")


def test_train_ddp_on_two_processes_reports_once_and_matches_one_process(tiny_dataset, tmp_path):
    """`train shape --ddp` under torchrun: exit 0, one summary line (rank 0's), one model
    file that loads, and a validation figure near the single-process one's. Near, not equal:
    rank 1 draws augmentations of its own, and two epochs on two scenes scored on one leave
    that draw's noise in the figure (5% on the scenes of frames version 1, 10% on those of
    version 2); that the steps themselves match one process's is the gloo tests' above."""
    from clutter_shape.shape.model_io import load_shape_model

    train = ["-m", "clutter_shape.cli.main", "train", "shape", tiny_dataset, "--epochs", "2", "--scenes", "2"]
    train += ["--val-scenes", "1", "--quiet"]
    alone = _run([sys.executable, *train, "--out", tmp_path / "alone.pt"])
    assert alone.returncode == 0, alone.stderr
    parallel = _run([*TORCHRUN, *train, "--out", tmp_path / "ddp.pt", "--ddp"])
    assert parallel.returncode == 0, parallel.stderr
    assert "Traceback" not in parallel.stderr
    lines = parallel.stdout.strip().splitlines()
    said_alone = alone.stdout.strip().replace("alone.pt", "ddp.pt")
    assert len(lines) == 1 and lines[0].split(" in ")[0] == said_alone.split(" in ")[0]  # "...: N instances of ..."
    model = load_shape_model(tmp_path / "ddp.pt")
    single = load_shape_model(tmp_path / "alone.pt")
    cd = model.training["final_val_cd_mm2"]["full"]
    assert cd == pytest.approx(single.training["final_val_cd_mm2"]["full"], rel=0.2)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["alone.pt", "alone.pt.checkpoint", "ddp.pt", "ddp.pt.checkpoint"]
    )


def test_ddp_outside_torchrun_is_a_one_line_error(tiny_dataset, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    command = [sys.executable, "-m", "clutter_shape.cli.main", "train", "shape", tiny_dataset, "--ddp"]
    command += ["--out", tmp_path / "m.pt"]
    done = subprocess.run(list(map(str, command)), capture_output=True, text=True, env=env)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--ddp runs under torchrun" in done.stderr
    assert list(tmp_path.iterdir()) == []
