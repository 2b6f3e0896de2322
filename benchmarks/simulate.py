"""Throughput of `clutter-shape simulate`: scenes per minute with 1 and 2 workers.

    python benchmarks/simulate.py [--scenes 10] [--objects 10] [--workers 1 2]
                                  [--sensor kinect|ideal] [--library ycb+procedural]

Each run writes complete 640x480, five-view scenes (simulation, rendering, the sensor
model, silhouettes, PNG/JSON/npz output) into a fresh temporary folder; convex
decompositions and procedural meshes are cached before timing starts, as they are
after a dataset's first scenes.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from clutter_shape.objects.library import DEFAULT_SIMULATION_LIBRARY, load_library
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
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--sensor", choices=SENSOR_KINDS, default="kinect")
    parser.add_argument("--library", default=DEFAULT_SIMULATION_LIBRARY)
    args = parser.parse_args()

    warm_caches(args.library)
    config = SimulationConfig(sensor=SensorConfig(kind=args.sensor))
    print(f"library {args.library}, sensor {args.sensor}")
    rates = {}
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
            )
            elapsed = time.perf_counter() - start
            size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file()) / args.scenes
        rates[workers] = 60.0 * args.scenes / elapsed
        print(
            f"workers={workers}: {args.scenes} scenes of {args.objects} objects in {elapsed:.1f} s "
            f"= {rates[workers]:.1f} scenes/min ({elapsed / args.scenes:.2f} s/scene, {size / 1e6:.1f} MB/scene)"
        )
    if 1 in rates:
        for workers, rate in rates.items():
            if workers != 1:
                print(f"speed-up with {workers} workers: {rate / rates[1]:.2f}x")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"peak memory: main process {peak:.0f} MiB, largest worker {children:.0f} MiB")


if __name__ == "__main__":
    main()
