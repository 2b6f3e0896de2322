"""``clutter-shape simulate``: write simulated clutter scenes."""

from __future__ import annotations

import argparse
from pathlib import Path

from clutter_shape.objects.library import DEFAULT_SIMULATION_LIBRARY, absolute_library_spec
from clutter_shape.sim.backends import BACKENDS
from clutter_shape.sim.config import SimulationConfig
from clutter_shape.sim.generate import PRESETS, generate_split, parse_object_range
from clutter_shape.sim.sensor import SENSOR_KINDS, SensorConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "simulate",
        help="write simulated clutter scenes (BOP-compatible)",
        description="Drop A..B objects into the workspace per scene, let them settle, render the five-camera "
        "rig and write OUT/SPLIT/<scene>. Reruns skip complete scenes; a seed fixes every file.",
    )
    parser.add_argument("out", type=Path, help="dataset folder (created if missing)")
    parser.add_argument("--split", required=True, help="split name, e.g. train, test, test_hard")
    parser.add_argument("--scenes", type=int, required=True, help="number of scenes in the split")
    parser.add_argument(
        "--objects",
        required=True,
        help="objects dropped per scene: N, A-B, or a preset ("
        + ", ".join(f"{name}={low}-{high}" for name, (low, high) in PRESETS.items())
        + ")",
    )
    parser.add_argument("--seed", type=int, required=True, help="random seed of the split")
    parser.add_argument(
        "--instances",
        choices=("train", "test"),
        help="training or held-out instances (default: test when the split name starts with 'test')",
    )
    parser.add_argument(
        "--library",
        default=DEFAULT_SIMULATION_LIBRARY,
        help="object library: a file (YAML/JSON), a built-in name (ycb, procedural), or several joined by '+' "
        f"(default: {DEFAULT_SIMULATION_LIBRARY}, YCB meshes and procedural instances, half of each category each)",
    )
    parser.add_argument(
        "--sensor",
        choices=SENSOR_KINDS,
        default="kinect",
        help="depth and colour model: kinect (Kinect-v1-class noise, missing depth, quantisation; the default) "
        "or ideal (the renderer's exact images)",
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="process: a pool of --workers processes on this machine (the default); ray: Ray tasks, on a local "
        "Ray with --workers CPUs or on the cluster at --address (the same files either way)",
    )
    parser.add_argument(
        "--address",
        help="with --backend ray: the cluster's HOST:PORT (or 'auto'); every node must see OUT and have "
        "clutter-shape installed",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    config = SimulationConfig(sensor=SensorConfig(kind=args.sensor))
    objects = parse_object_range(args.objects, config.workspace.max_objects)
    # Absolute, so that worker processes find it whatever their working folder.
    library = absolute_library_spec(args.library)
    done = generate_split(
        args.out,
        args.split,
        args.scenes,
        objects,
        args.seed,
        instances=args.instances,
        library_path=library,
        workers=args.workers,
        config=config,
        progress=not args.quiet,
        backend=args.backend,
        address=args.address,
    )
    print(f"{args.out / args.split}: {len(done)} new scene(s), {args.scenes - len(done)} already complete")
    return 0
