"""``clutter-shape simulate``: write simulated clutter scenes."""

from __future__ import annotations

import argparse
from pathlib import Path

from clutter_shape.sim.config import SimulationConfig
from clutter_shape.sim.generate import PRESETS, generate_split, parse_object_range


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
    parser.add_argument("--library", help="object library file (YAML/JSON); default: the built-in YCB library")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    config = SimulationConfig()
    objects = parse_object_range(args.objects, config.workspace.max_objects)
    # Absolute, so that worker processes find it whatever their working folder.
    library = None if args.library is None else str(Path(args.library).expanduser().resolve())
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
    )
    print(f"{args.out / args.split}: {len(done)} new scene(s), {args.scenes - len(done)} already complete")
    return 0
