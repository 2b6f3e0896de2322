"""The closed-form 3x3 symmetric eigen solver against LAPACK (``torch.linalg.eigh``)."""

from __future__ import annotations

import numpy as np
import torch

from clutter_shape.geometry.eigen3 import smallest_eigenvector, symmetric_eigenvalues


def _covariances(rng: np.random.Generator, count: int, spread: tuple[float, float, float]) -> torch.Tensor:
    """Covariances of 16 points drawn with these standard deviations along random axes."""
    points = rng.normal(size=(count, 16, 3)) * np.asarray(spread)
    axes = np.linalg.qr(rng.normal(size=(count, 3, 3)))[0]
    points = points @ axes
    points -= points.mean(axis=1, keepdims=True)
    return torch.from_numpy(np.swapaxes(points, 1, 2) @ points / 16)


def test_eigenvalues_and_the_normal_agree_with_lapack_on_flat_curved_and_thin_neighbourhoods():
    rng = np.random.default_rng(0)
    for spread in [(1.0, 0.5, 0.02), (1.0, 1.0, 0.3), (1.0, 0.01, 0.001), (1.0, 0.7, 0.4)]:
        matrices = _covariances(rng, 500, spread)
        values, vectors = torch.linalg.eigh(matrices)
        closed = symmetric_eigenvalues(matrices)
        assert torch.allclose(closed, values, rtol=0, atol=1e-12 * float(values.abs().max()))
        assert torch.all(closed[:, 0] <= closed[:, 1]) and torch.all(closed[:, 1] <= closed[:, 2])
        normal = smallest_eigenvector(matrices, closed[:, 0])
        assert torch.allclose(normal.norm(dim=1), torch.ones(500, dtype=torch.float64))
        # The sign of an eigenvector is free.
        assert torch.all((normal * vectors[..., 0]).sum(dim=1).abs() > 1 - 1e-9)


def test_a_hand_made_matrix_and_the_degenerate_ones():
    matrix = torch.tensor([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 5.0]], dtype=torch.float64)
    values = symmetric_eigenvalues(matrix)
    assert torch.allclose(values, torch.tensor([1.0, 3.0, 5.0], dtype=torch.float64))
    normal = smallest_eigenvector(matrix, values[0])
    assert torch.allclose(normal.abs(), torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64) / np.sqrt(2))
    # A multiple of the identity (one point repeated): all three values, a zero vector, no NaN.
    identity = 0.25 * torch.eye(3, dtype=torch.float64)
    assert torch.allclose(symmetric_eigenvalues(identity), torch.full((3,), 0.25, dtype=torch.float64))
    assert torch.equal(
        smallest_eigenvector(identity, torch.tensor(0.25, dtype=torch.float64)), torch.zeros(3, dtype=torch.float64)
    )
    # Points on a line: the two smallest are 0 and any unit vector across the line will do.
    line = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    values = symmetric_eigenvalues(line)
    assert torch.allclose(values, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-7)
    across = smallest_eigenvector(line, values[0])
    assert torch.isfinite(across).all() and abs(float(across[0])) < 1e-6


def test_tiny_matrices_give_finite_values_and_unit_vectors():
    """Where spread cubed or the cross products' squared norms would underflow, the values
    stay finite and the vector a unit vector (float64 and float32)."""
    for matrix in (
        torch.diag(torch.tensor([1e-120, 2e-120, 0.0], dtype=torch.float64)),
        torch.diag(torch.tensor([1e-16, 2e-16, 0.0], dtype=torch.float32)),
    ):
        values = symmetric_eigenvalues(matrix)
        assert torch.isfinite(values).all()
        largest = float(matrix.abs().max())
        assert torch.allclose(values, torch.diagonal(matrix).sort().values, rtol=0, atol=1e-6 * largest)
        normal = smallest_eigenvector(matrix, values[0])
        assert torch.allclose(normal.abs(), torch.tensor([0.0, 0.0, 1.0], dtype=matrix.dtype))
