"""Nothing lost: `segment`, `estimate`, `predict` over a split and every `train`, killed with
SIGKILL at a random moment and run again, give the files of a run that was never
interrupted (`simulate`: tests/test_generation.py; the training engine alone:
tests/test_training_engine.py).

Each command writes a scene's files to their places atomically and its last file
(segmentation.npz, objects.json) last, so a scene is either done or redone; training
rewrites its checkpoint atomically after every epoch and resumes from it. The random
moment falls anywhere from the start to the end of the killed run's work.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

COMMANDS = {
    "segment": lambda split, out: ["segment", split, "--method", "point", "--out", out],
    "estimate": lambda split, out: ["estimate", split, "--segmentation", "gt", "--out", out, "--quiet"],
    "predict": lambda split, out: ["predict", split, "--out", out, "--quiet"],
}
TIMING_KEYS = {"seconds"}
"""What differs between two runs by nature: wall times."""


def run(argv: list, wait: float | None = None) -> float:
    """Run the command; with ``wait``, SIGKILL it (and anything it started) after ``wait`` s.
    Returns how long it ran."""
    command = [sys.executable, "-m", "clutter_shape.cli.main", *map(str, argv)]
    start = time.monotonic()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    if wait is None:
        _, err = process.communicate(timeout=600)
        assert process.returncode == 0, err.decode()
        return time.monotonic() - start
    try:
        process.wait(timeout=wait)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    return time.monotonic() - start


def contents(root: Path) -> dict[str, object]:
    """Every file under ``root``: JSON as data without its timings, archives as arrays,
    the rest as bytes."""
    out: dict[str, object] = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        name = path.relative_to(root).as_posix()
        if path.suffix == ".json":
            out[name] = _without_timings(json.loads(path.read_text()))
        elif path.suffix == ".npz":
            with np.load(path) as data:
                out[name] = {k: data[k].tobytes() for k in data.files}
        else:
            out[name] = path.read_bytes()
    return out


def _without_timings(data: object) -> object:
    if isinstance(data, dict):
        return {k: _without_timings(v) for k, v in data.items() if k not in TIMING_KEYS}
    if isinstance(data, list):
        return [_without_timings(v) for v in data]
    return data


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_killed_run_resumes_to_the_files_of_an_uninterrupted_one(name, tiny_dataset, tmp_path):
    split = tiny_dataset / "train"  # two scenes
    make = COMMANDS[name]
    whole = run(make(split, tmp_path / "whole"))
    moment = random.Random(f"{name}-kill").uniform(0.2, 0.9) * whole
    run(make(split, tmp_path / "killed"), wait=moment)
    run(make(split, tmp_path / "killed"))  # every file in place, no temporary a killed write left
    expected, resumed = contents(tmp_path / "whole"), contents(tmp_path / "killed")
    assert sorted(resumed) == sorted(expected)
    assert [k for k in expected if expected[k] != resumed[k]] == []


TRAININGS = {
    "shape": ["shape"],
    "pose": ["pose"],
    "direct-pose": ["direct-pose"],
    "point": ["segmentation", "--method", "point", "--no-compile"],
    "rgb": ["segmentation", "--method", "rgb"],
    "fused": ["segmentation", "--method", "fused"],
}
RUN_KEYS = {"seconds", "resumed_after_epoch"}
"""What a resumed training's record says of its runs rather than of its model."""


def model_contents(path: Path) -> dict:
    """A model file's payload without the record of how its runs went (loaded weights-only)."""
    import torch

    def strip(value: object) -> object:
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in RUN_KEYS}
        if isinstance(value, list | tuple):
            return [strip(v) for v in value]
        if isinstance(value, torch.Tensor):
            return ("tensor", value.dtype, tuple(value.shape), value.numpy().tobytes())
        return value

    return strip(torch.load(path, map_location="cpu", weights_only=True))


@pytest.mark.parametrize("name", sorted(TRAININGS))
def test_a_killed_training_resumes_to_the_weights_of_an_uninterrupted_one(name, tiny_dataset, tmp_path):
    """Two epochs on two scenes: the kill falls in the data loading, an epoch, a one-shot
    stage (refiner, classifier, tuning) or the writing of the model; the rerun resumes
    from the last checkpoint (or starts afresh) and writes the same model bit for bit."""
    train = ["train", *TRAININGS[name], tiny_dataset, "--epochs", "2", "--scenes", "2", "--val-scenes", "1"]
    whole = run([*train, "--out", tmp_path / "whole.pt", "--quiet"])
    moment = random.Random(f"{name}-train-kill").uniform(0.2, 0.95) * whole
    run([*train, "--out", tmp_path / "killed.pt", "--quiet"], wait=moment)
    run([*train, "--out", tmp_path / "killed.pt", "--quiet"])
    assert model_contents(tmp_path / "killed.pt") == model_contents(tmp_path / "whole.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["whole.pt", "whole.pt.checkpoint", "killed.pt", "killed.pt.checkpoint"]
    )
