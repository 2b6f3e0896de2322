"""Training steps through ``torch.compile`` (TorchInductor), with an eager fallback.

The point backbone is a chain of small memory-bound steps per kNN block (gather, batch
norm, ReLU, max, add) over tens of thousands of points. Run eagerly, each step reads and
writes its whole tensor; compiled, Inductor fuses them into a few C++ loops. On 2 CPU cores
a training step of the shipped network took 0.68 s compiled against 1.12 s eagerly
(``benchmarks/point_step.py``), for a one-off compile of about a minute. The network, its
parameters and its function are the same; only the order of floating-point operations
inside the fused loops changes, so a compiled run's weights agree with an eager run's to
rounding, not bit for bit. Two compiled runs on one machine agree bit for bit
(``tests/test_training_engine.py``).

Inductor needs a working C++ compiler on CPU (and Triton on a GPU). Where it has none,
``for_training`` says so in one line and the stage trains eagerly: slower, same settings.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch


def _probe(x: torch.Tensor) -> torch.Tensor:
    return torch.relu(x) * 2.0 + 1.0


@functools.cache
def compile_problem(device: str = "cpu") -> str | None:
    """Why ``torch.compile`` cannot build kernels for ``device`` here, or None when it can.
    Compiles and runs a three-op function once per process (a few seconds)."""
    try:
        torch.compile(_probe, dynamic=False)(torch.ones(8, device=device))
    except Exception as exc:  # any failure of the compiler stack means: train eagerly
        lines = str(exc).strip().splitlines()
        return f"{type(exc).__name__}: {lines[0] if lines else 'no message'}"[:200]
    return None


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
