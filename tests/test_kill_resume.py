"""Nothing lost: `segment`, `estimate` and `predict` over a split, killed with SIGKILL at a
random moment and run again, give the files of a run that was never interrupted (`simulate`:
tests/test_generation.py; training: tests/test_training_engine.py and the shape and pose
training tests).

Each command writes a scene's files to their places atomically and its last file
(segmentation.npz, objects.json) last, so a scene is either done or redone; the random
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
