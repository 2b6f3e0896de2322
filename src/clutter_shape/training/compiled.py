"""Training steps through ``torch.compile`` (TorchInductor), with an eager fallback.

The point backbone is a chain of small memory-bound steps per kNN block (gather, batch
norm, ReLU, max, add) over tens of thousands of points. Run eagerly, each step reads and
writes its whole tensor; compiled, Inductor fuses them into a few C++ loops. On 2 CPU cores
a training step of the shipped network took 0.72 s compiled against 1.28 s eagerly
(``benchmarks/point_step.py``), for compiles of one to two minutes in a run's first epoch.
The network and its function are the same; only the order of floating-point operations
inside the fused loops changes, so a step's loss and gradients agree with eager ones to
rounding, and the trained weights drift apart from an eager run's as rounding does (two
seeds' worth, not a bug). Two compiled runs in one process agree bit for bit
(``tests/test_training_engine.py``).

Inductor needs a working C++ compiler on CPU (and Triton on a GPU). Where it has none,
``for_training`` says so in one line and the stage trains eagerly: slower, same settings.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch


def _probe(x: torch.Tensor) -> torch.Tensor:
    return (torch.relu(x) * 2.0 + 1.0).sum()


@functools.cache
def compile_problem(device: str = "cpu") -> str | None:
    """Why ``torch.compile`` cannot build kernels for ``device`` here, or None when it can.
    Compiles a small function as training does (symbolic sizes, forward and backward) and
    runs it, once per process and device (a few seconds)."""
    try:
        x = torch.ones(8, device=device, requires_grad=True)
        torch.compile(_probe, dynamic=True)(x).backward()
    except Exception as exc:  # any failure of the compiler stack means: train eagerly
        return f"{type(exc).__name__}: {_reason(str(exc))}"[:200]
    return None


def _reason(message: str) -> str:
    """The informative line of a compiler error (dynamo wraps the backend's error in a
    "backend='inductor' raised:" line and ends with a hint to set TORCHDYNAMO_VERBOSE)."""
    lines = [line.strip() for line in message.splitlines()]
    useful = [line for line in lines if line and not line.startswith(("backend=", "Set TORCHDYNAMO"))]
    return useful[0] if useful else "no message"


def for_training(
    network: torch.nn.Module, enabled: bool, device: str, say: Callable[[str], None]
) -> tuple[torch.nn.Module, bool]:
    """The module to call in training steps, and whether it is compiled. The compiled module
    shares ``network``'s parameters, so the optimiser, ``state_dict`` and checkpoints keep
    using ``network`` itself; validation calls ``network`` too (without gradients the blocks
    take another form, which would compile a second graph for a few scenes).
    ``dynamic=True``: every batch has another number of points, and one graph with symbolic
    sizes serves them all instead of a compile per size."""
    if not enabled:
        return network, False
    problem = compile_problem(device)
    if problem is not None:
        say(f"torch.compile does not work here ({problem}); training eagerly, which is slower")
        return network, False
    return torch.compile(network, dynamic=True), True
