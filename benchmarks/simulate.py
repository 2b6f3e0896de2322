"""Throughput of `clutter-shape simulate`: scenes per minute with 1 and 2 workers, on the
process pool and on a local Ray.

    python benchmarks/simulate.py [--scenes 10] [--objects 10] [--workers 1 2]
                                  [--backends process ray] [--sensor kinect|ideal]
                                  [--library ycb+procedural]

Each run writes complete 640x480, five-view scenes (simulation, rendering, the sensor
model, silhouettes, PNG/JSON/npz output) into a fresh temporary folder; convex
decompositions and procedural meshes are cached before timing starts, as they are
after a dataset's first scenes. Ray's time includes starting and stopping its local
instance, as `simulate --backend ray` pays it.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from clutter_shape.objects.library import DEFAULT_SIMULATION_LIBRARY, load_library
from clutter_shape.sim.backends import BACKENDS
from clutter_shape.sim.config import SimulationConfig
from clutter_shape.sim.generate import generate_split
from clutter_shape.sim.sensor import SENSOR_KINDS, SensorConfig


def warm_caches(library_spec: str) -> None:
    library = load_library(library_spec)
    for model in library.models:
        library.collision_pieces(model)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--objects", type=int, default=10)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=["process"])
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--sensor", choices=SENSOR_KINDS, default="kinect")
    parser.add_argument("--library", default=DEFAULT_SIMULATION_LIBRARY)
    args = parser.parse_args()

    warm_caches(args.library)
    config = SimulationConfig(sensor=SensorConfig(kind=args.sensor))
    print(f"library {args.library}, sensor {args.sensor}")
    rates = {}
    for backend in args.backends:
        for workers in args.workers:
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                generate_split(
                    Path(tmp),
                    "bench",
                    args.scenes,
                    (args.objects, args.objects),
                    args.seed,
                    library_path=args.library,
                    workers=workers,
                    config=config,
                    progress=False,
                    backend=backend,
                )
                elapsed = time.perf_counter() - start
                size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file()) / args.scenes
            rates[backend, workers] = rate = 60.0 * args.scenes / elapsed
            print(
                f"{backend}, workers={workers}: {args.scenes} scenes of {args.objects} objects in {elapsed:.1f} s "
                f"= {rate:.1f} scenes/min ({elapsed / args.scenes:.2f} s/scene, {size / 1e6:.1f} MB/scene)"
            )
    for (backend, workers), rate in rates.items():
        if workers != 1 and (backend, 1) in rates:
            print(f"{backend}: speed-up with {workers} workers: {rate / rates[backend, 1]:.2f}x")
        if backend != "process" and ("process", workers) in rates:
            print(f"{backend} against the process pool, {workers} workers: {rate / rates['process', workers]:.2f}x")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"peak memory: main process {peak:.0f} MiB, largest worker {children:.0f} MiB")


if __name__ == "__main__":
    main()
