"""Memory of a long `clutter-shape simulate` run: the resident memory of the command and its
worker processes, sampled while it writes a 200-scene split with 2 workers.

    python benchmarks/simulate_memory.py [--scenes 200] [--workers 2] [--objects random] [--every 5]

PyBullet never frees the vertex lists of visual shapes (about 40 MB a scene), so a worker
that lived for the whole run would grow without bound; the pool replaces each worker every
``sim.backends.SCENES_PER_PROCESS`` scenes. The curve printed is what that buys: the total
stays in a band instead of climbing with the scene count. It reads /proc (Linux).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def descendants(pid: int) -> list[int]:
    """``pid`` and every process below it."""
    found, todo = [], [pid]
    while todo:
        current = todo.pop()
        found.append(current)
        for task in Path(f"/proc/{current}/task").glob("*"):
            try:
                todo += [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
    return found


def resident_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--objects", default="random")
    parser.add_argument("--seed", type=int, default=1100)
    parser.add_argument("--every", type=float, default=5.0, help="seconds between samples")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        split = Path(tmp) / "data" / "bench"
        command = [sys.executable, "-m", "clutter_shape.cli.main", "simulate", str(Path(tmp) / "data")]
        command += ["--split", "bench", "--scenes", str(args.scenes), "--objects", args.objects]
        command += ["--seed", str(args.seed), "--workers", str(args.workers), "--quiet"]
        start = time.perf_counter()
        run = subprocess.Popen(command, stdout=subprocess.DEVNULL)
        rows = []
        print(f"{'s':>6} {'scenes':>6} {'total MiB':>10} {'largest MiB':>12} {'processes':>9}")
        while run.poll() is None:
            memory = [resident_mib(p) for p in descendants(run.pid)]
            done = len([p for p in split.glob("0*") if p.is_dir()]) if split.is_dir() else 0
            rows.append((time.perf_counter() - start, done, sum(memory), max(memory, default=0.0)))
            print(f"{rows[-1][0]:6.0f} {done:6d} {rows[-1][2]:10.0f} {rows[-1][3]:12.0f} {len(memory):9d}", flush=True)
            time.sleep(args.every)
        if run.returncode != 0:
            raise SystemExit(f"simulate failed with status {run.returncode}")
    elapsed = time.perf_counter() - start
    steady = [r for r in rows if r[1] >= 10]  # past the first scenes (imports, caches)
    first, last = steady[: max(1, len(steady) // 4)], steady[-max(1, len(steady) // 4) :]

    def mean(part: list[tuple[float, int, float, float]]) -> float:
        return sum(r[2] for r in part) / len(part)

    print(f"{args.scenes} scenes in {elapsed:.0f} s with {args.workers} workers")
    print(f"total memory: first quarter {mean(first):.0f} MiB, last quarter {mean(last):.0f} MiB "
          f"(ratio {mean(last) / mean(first):.2f}), peak {max(r[2] for r in rows):.0f} MiB")  # fmt: skip


if __name__ == "__main__":
    main()
