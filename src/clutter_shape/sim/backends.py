"""Where the scenes of a split are made: worker processes on this machine (``process``), or
Ray tasks on this machine or a cluster (``ray``). Scene ``i`` depends only on the split's
seed and ``i``, so both write the same files, byte for byte."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing import util as mp_util
from pathlib import Path
from typing import Literal

import numpy as np

from clutter_shape.dataset.writer import write_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.library import InstanceSet, load_library
from clutter_shape.sim.config import SimulationConfig
from clutter_shape.sim.simulator import Simulator, scene_seed

Backend = Literal["process", "ray"]
BACKENDS: tuple[str, ...] = ("process", "ray")


@dataclass(frozen=True)
class GenerationJob:
    """Everything a worker needs to make scenes of one split."""

    split_dir: Path
    library_path: str | None
    instances: InstanceSet
    objects: tuple[int, int]
    seed: int
    config: SimulationConfig
    parent_pid: int
    """The generating process: a worker whose parent changed takes no new scene."""


SCENES_PER_PROCESS = 20
"""Scenes a worker process makes before it is replaced (bounds its memory near 1 GB)."""

_WORKER: tuple[GenerationJob, Simulator] | None = None


def make_scene(job: GenerationJob, simulator: Simulator, index: int) -> int:
    """Simulate scene ``index`` of the split and write it (atomically: a temporary folder
    renamed into place)."""
    low, high = job.objects
    count = int(np.random.default_rng([job.seed, index, 1]).integers(low, high + 1))
    record = simulator.simulate(count, scene_seed(job.seed, index))
    write_scene(job.split_dir, index, record, job.config.rig.depth_scale)
    return index


def _init_worker(job: GenerationJob) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    simulator = Simulator(load_library(job.library_path), job.instances, job.config)
    _WORKER = (job, simulator)
    # Pool workers leave through os._exit: close the simulator (its temporary textures)
    # in multiprocessing's own exit hook.
    mp_util.Finalize(simulator, simulator.close, exitpriority=10)


def _make_scene(index: int) -> int:
    assert _WORKER is not None, "worker not initialised"
    job, simulator = _WORKER
    if os.getppid() != job.parent_pid:  # the run was killed: take no new scene (idle workers end on EOF)
        os._exit(1)
    return make_scene(job, simulator, index)


def run_processes(job: GenerationJob, todo: list[int], workers: int) -> Iterator[int]:
    """Make the scenes in worker processes, which are replaced every ``SCENES_PER_PROCESS``
    scenes: PyBullet never frees the vertex lists of visual shapes (about 40 MB a
    scene), so a long-lived process would grow without bound."""
    if not todo:
        return
    context = mp.get_context("spawn")  # no PyBullet state is inherited across a fork
    processes = min(workers, len(todo))
    pool = context.Pool(processes, _init_worker, (job,), maxtasksperchild=SCENES_PER_PROCESS)
    try:
        yield from pool.imap_unordered(_make_scene, todo)
        pool.close()  # workers exit normally and run their exit hooks
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _ray_chunk(job: GenerationJob, indices: list[int]) -> list[int]:
    """One Ray task: a fresh simulator makes a few scenes (the task's worker process then
    exits, ``max_calls=1``, so PyBullet's leak is bounded as the pool's is)."""
    simulator = Simulator(load_library(job.library_path), job.instances, job.config)
    try:
        return [make_scene(job, simulator, index) for index in indices]
    finally:
        simulator.close()


def run_ray(job: GenerationJob, todo: list[int], workers: int, address: str | None = None) -> Iterator[int]:
    """Make the scenes as Ray tasks of up to ``SCENES_PER_PROCESS`` scenes each, yielding
    each task's scenes as it finishes. Without ``address`` a local Ray with ``workers`` CPUs
    is started (and stopped after); with one (``HOST:PORT``, or ``auto``) the tasks run on
    that cluster, whose every node must see ``job.split_dir`` (a shared file system) and
    have clutter-shape installed."""
    if not todo:
        return
    try:
        import ray
    except ImportError:
        raise ClutterShapeError("--backend ray needs Ray: pip install 'clutter-shape[ray]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            if address is None:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
            else:
                ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"--address {address}: cannot reach a Ray cluster" if address else "cannot start a local Ray"
            raise ClutterShapeError(f"{where} ({str(exc).splitlines()[0][:200]})") from None
    pending: list = []
    try:
        task = ray.remote(num_cpus=1, max_calls=1)(_ray_chunk)
        size = max(1, min(SCENES_PER_PROCESS, math.ceil(len(todo) / max(workers, 1))))
        pending = [task.remote(job, todo[i : i + size]) for i in range(0, len(todo), size)]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            try:
                done = ray.get(finished[0])
            except ray.exceptions.RayTaskError as exc:  # what a task raised, as the pool would raise it
                cause = exc.cause if isinstance(exc.cause, ClutterShapeError) else None
                raise cause or ClutterShapeError(f"a Ray task failed: {str(exc).splitlines()[0][:200]}") from None
            yield from done
    except BaseException:
        for ref in pending:  # an interrupted run takes no new scene; written ones stay
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def run_scenes(
    job: GenerationJob, todo: list[int], workers: int, backend: Backend = "process", address: str | None = None
) -> Iterator[int]:
    """The scenes ``todo`` made by ``backend``, each index yielded once its scene is written."""
    if backend == "ray":
        return run_ray(job, todo, workers, address)
    return run_processes(job, todo, workers)
