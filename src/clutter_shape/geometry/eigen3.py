"""Eigenvalues of many 3x3 symmetric matrices in closed form, and the smallest one's vector.

Per-point shape features (a neighbourhood's normal, curvature, linearity) need the
eigen-decomposition of one 3x3 covariance per point: a few thousand per proposal, a
million per scene's proposals. ``torch.linalg.eigh`` solves them one LAPACK call at a
time; the trigonometric solution of the characteristic cubic (Smith, "Eigenvalues of a
symmetric 3x3 matrix", Communications of the ACM 4(4), 1961) is a handful of
element-wise operations over the whole batch, several times faster on a CPU. In double
precision it agrees with LAPACK to about 1e-15 of the largest eigenvalue where the
eigenvalues are apart, and to about 1e-8 where two coincide (the arc cosine is steep
there). Where the two smallest coincide (points on a line, or a single point), the
smallest's vector is undefined either way: this one is some unit vector of that
eigenspace, or zero when the whole matrix is a multiple of the identity.
"""

from __future__ import annotations

import math

import torch


def symmetric_eigenvalues(matrices: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) symmetric -> (..., 3) eigenvalues in ascending order (as ``eigh``; where
    two coincide, the middle one, found from the trace, may fall below the smallest by a
    rounding error)."""
    a00, a11, a22 = matrices[..., 0, 0], matrices[..., 1, 1], matrices[..., 2, 2]
    a01, a02, a12 = matrices[..., 0, 1], matrices[..., 0, 2], matrices[..., 1, 2]
    mean = (a00 + a11 + a22) / 3
    b00, b11, b22 = a00 - mean, a11 - mean, a22 - mean
    spread = torch.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6)
    # det((A - mean I) / spread) / 2 = cos(3 phi); a multiple of the identity has spread 0.
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    # spread ** 3 underflows to 0 for tiny matrices (about 1e-100 in float64): cos(3 phi) = 0 there.
    denominator = 2 * spread**3
    half_det = torch.where(denominator > 0, det / torch.where(denominator > 0, denominator, 1.0), 0.0)
    phi = torch.acos(half_det.clamp(-1.0, 1.0)) / 3
    largest = mean + 2 * spread * torch.cos(phi)
    smallest = mean + 2 * spread * torch.cos(phi + 2 * math.pi / 3)
    return torch.stack([smallest, 3 * mean - largest - smallest, largest], dim=-1)


def smallest_eigenvector(matrices: torch.Tensor, smallest: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) symmetric and their smallest eigenvalues (...,) -> (..., 3) unit vectors:
    the cross product of two rows of A - smallest I (which span the other two
    eigenvectors), of the three pairs the one of largest norm, for accuracy."""
    shifted = matrices - smallest[..., None, None] * torch.eye(3, dtype=matrices.dtype, device=matrices.device)
    # Scaled by a power of two near its largest entry (exact: the same vector bit for bit),
    # so that the squared norms of tiny matrices' cross products do not underflow.
    _, exponent = torch.frexp(shifted.abs().amax(dim=(-2, -1), keepdim=True))
    shifted = torch.ldexp(shifted, -exponent)
    rows = shifted.unbind(dim=-2)
    crosses = torch.stack(
        [
            torch.linalg.cross(rows[0], rows[1]),
            torch.linalg.cross(rows[0], rows[2]),
            torch.linalg.cross(rows[1], rows[2]),
        ],
        dim=-2,
    )
    norms = crosses.norm(dim=-1)
    best = norms.argmax(dim=-1, keepdim=True)
    vector = crosses.gather(-2, best[..., None].expand(*best.shape, 3)).squeeze(-2)
    return vector / norms.gather(-1, best).clamp_min(torch.finfo(matrices.dtype).tiny)
