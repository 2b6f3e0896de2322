"""Generating a split: many scenes, resumable, deterministic, over worker processes."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from tqdm import tqdm

from clutter_shape.dataset import layout
from clutter_shape.dataset.manifest import new_manifest, register_split
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.library import InstanceSet, load_library
from clutter_shape.sim.backends import BACKENDS, Backend, GenerationJob, run_scenes
from clutter_shape.sim.config import SimulationConfig

PRESETS: dict[str, tuple[int, int]] = {"easy": (5, 5), "normal": (10, 10), "hard": (15, 15), "random": (5, 15)}
"""Object counts of the paper's clutter levels."""


def parse_object_range(text: str, max_objects: int) -> tuple[int, int]:
    """``"5-15"``, ``"10"`` or a preset name -> (A, B), checked against ``max_objects``."""
    text = text.strip()
    if text in PRESETS:
        low, high = PRESETS[text]
    else:
        match = re.fullmatch(r"(-?\d+)(?:\s*-\s*(-?\d+))?", text)
        if match is None:
            raise ClutterShapeError(f"--objects {text!r}: expected N, A-B or one of {', '.join(PRESETS)}")
        low = int(match.group(1))
        high = int(match.group(2)) if match.group(2) is not None else low
    check_object_range(low, high, max_objects, f"--objects {text}")
    return low, high


def check_object_range(low: int, high: int, max_objects: int, what: str) -> None:
    """Raise ClutterShapeError unless 1 <= low <= high <= max_objects."""
    if low < 1:
        raise ClutterShapeError(f"{what}: a scene needs at least 1 object")
    if low > high:
        raise ClutterShapeError(f"{what}: A ({low}) must not exceed B ({high})")
    if high > max_objects:
        raise ClutterShapeError(f"{what}: at most {max_objects} objects fit the workspace")


def default_instances(split: str) -> InstanceSet:
    """Held-out instances for splits named ``test...``, training instances otherwise."""
    return "test" if split.startswith("test") else "train"


def _remove_stale_temporaries(split_dir: Path) -> None:
    """Delete half-written scenes of runs that are no longer alive."""
    for path in split_dir.glob(f"{layout.TMP_PREFIX}*"):
        pid = path.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
            continue
        shutil.rmtree(path, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def generate_split(
    out: Path,
    split: str,
    scenes: int,
    objects: tuple[int, int],
    seed: int,
    instances: InstanceSet | None = None,
    library_path: str | None = None,
    workers: int = 1,
    config: SimulationConfig | None = None,
    progress: bool = True,
    backend: Backend = "process",
    address: str | None = None,
) -> list[int]:
    """Write ``scenes`` scenes into ``out/split``, skipping complete ones; returns the new indices.

    Scene ``i`` depends only on ``seed`` and ``i``: a resumed, a parallel and a serial run,
    and the process pool and Ray (``backend``, ``address``: ``sim.backends``), write
    identical files.
    """
    config = config or SimulationConfig()
    if scenes < 1:
        raise ClutterShapeError(f"--scenes must be at least 1, got {scenes}")
    if workers < 1:
        raise ClutterShapeError(f"--workers must be at least 1, got {workers}")
    cpus = os.cpu_count() or 1
    if workers > cpus and address is None:
        raise ClutterShapeError(f"--workers {workers}: this machine has {cpus} CPUs (each worker needs one)")
    if backend not in BACKENDS:
        raise ClutterShapeError(f"--backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise ClutterShapeError("--address applies to --backend ray only")
    if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", split):
        raise ClutterShapeError(f"--split {split!r}: use letters, digits, '_', '-' and '.'")
    if seed < 0:
        raise ClutterShapeError(f"--seed must be non-negative, got {seed}")
    low, high = objects
    check_object_range(low, high, config.workspace.max_objects, f"--objects {low}-{high}")
    if out.exists() and not out.is_dir():
        raise ClutterShapeError(f"{out} exists and is not a folder")
    instances = instances or default_instances(split)

    library = load_library(library_path)
    library.verify()
    library.instance_pool(instances)  # fails early if the set is empty

    out.mkdir(parents=True, exist_ok=True)
    manifest = new_manifest(config.rig.to_json(), library.to_json(), config.to_json())
    settings = {"scenes": scenes, "objects": [low, high], "seed": seed, "instances": instances}
    register_split(out, manifest, split, settings)
    split_dir = out / split
    split_dir.mkdir(exist_ok=True)
    _remove_stale_temporaries(split_dir)

    todo = [i for i in range(scenes) if not (split_dir / layout.scene_name(i)).is_dir()]
    job = GenerationJob(split_dir, library_path, instances, (low, high), seed, config, os.getpid())
    done = []
    with tqdm(
        total=scenes, initial=scenes - len(todo), desc=f"simulate {split}", unit="scene", disable=not progress
    ) as bar:
        for index in run_scenes(job, todo, workers, backend, address):
            done.append(index)
            bar.update(1)
    return sorted(done)
