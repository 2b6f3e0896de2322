"""Data-parallel training against one process: `train TASK` run alone and under torchrun on N
processes, each with every seed given (the spread between seeds is the noise).

    python benchmarks/ddp.py DATASET [--task shape] [--processes 2] [--seeds 0 1 ...]
                             [--scenes 100] [--epochs E] [--out DIR]

Prints each run's wall time and final validation figure (shape: chamfer distance of the
full deformation, mm^2; pose, direct-pose: % within 10 deg 5 cm; segmentation: mAP), then
the mean over the seeds of each, the difference for each seed, and the spread between
seeds. Models land in DIR (default: a temporary folder); a run whose model is there
already is read, not repeated, so an interrupted benchmark resumes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

FIGURES = {
    "shape": ("val CD full (mm^2)", lambda record: record["final_val_cd_mm2"]["full"]),
    "pose": ("val 10deg5cm (%)", lambda record: record["final_val"]["10deg5cm"]),
    "direct-pose": ("val 10deg5cm (%)", lambda record: record["final_val"]["10deg5cm"]),
    "segmentation": ("val mAP", lambda record: 100 * record["final_val"]["mAP"]),
}


def train(command: list[str], out: Path, processes: int) -> float:
    """Run a training command unless its model exists; its wall time (NaN when read)."""
    if out.is_file():
        return float("nan")
    start = time.perf_counter()
    env = dict(os.environ)
    if processes > 1:  # the cores shared out (torchrun sets 1 and warns when this is unset)
        env["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // processes))
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--task", choices=sorted(FIGURES), default="shape")
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="ddp-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    options = [args.task, str(args.dataset), "--scenes", str(args.scenes), "--quiet"]
    if args.epochs is not None:
        options += ["--epochs", str(args.epochs)]
    cli = ["-m", "clutter_shape.cli.main", "train", *options]
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={args.processes}"]
    runs = [  # (label, command, model file, processes)
        (f"1 process, seed {seed}", [sys.executable, *cli, "--seed", str(seed)], f"single_{seed}.pt", 1)
        for seed in args.seeds
    ]
    runs += [
        (
            f"{args.processes} processes (DDP), seed {seed}",
            [*torchrun, *cli, "--seed", str(seed), "--ddp"],
            f"ddp{args.processes}_{seed}.pt",
            args.processes,
        )
        for seed in args.seeds
    ]
    name, figure_of = FIGURES[args.task]
    figures = []
    print(f"train {' '.join(options)}: {name}")
    for label, command, file, processes in runs:
        seconds = train([*command, "--out", str(out / file)], out / file, processes)
        record = torch.load(out / file, map_location="cpu", weights_only=True)["training"]
        figures.append(figure_of(record))
        print(
            f"  {label:28s} {figures[-1]:8.2f}   {seconds / 60:5.1f} min wall "
            f"({record['seconds'] / 60:.1f} min in the training record)"
        )
    single, parallel = np.array(figures[: len(args.seeds)]), np.array(figures[len(args.seeds) :])
    print(
        f"mean over seeds: 1 process {single.mean():.2f}, DDP {parallel.mean():.2f} "
        f"(DDP - 1 process {parallel.mean() - single.mean():+.2f}); same seed, DDP - 1 process: "
        + ", ".join(f"{d:+.2f}" for d in parallel - single)
        + f"; spread between seeds: 1 process {np.ptp(single):.2f}, DDP {np.ptp(parallel):.2f}"
    )


if __name__ == "__main__":
    main()
