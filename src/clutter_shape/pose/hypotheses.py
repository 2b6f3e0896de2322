"""Starting rotations for the pose fit of one instance (``pose.joint_fit``).

The fit converges from about 15-20 degrees away, so the starts must come that close to the
truth: the principal axes of the observed points, each canonical axis on each of them with
either sign (the 24 proper signed permutations: an elongated or flat object's axes are
among them, up to the partial view's tilt); upright and upside down with x along the
footprint's long side (a pile holds many standing cans, cups and mugs); and whatever
``extra`` rotations are given (the network's). Starts that the category's symmetry makes
the same are kept once.
"""

from __future__ import annotations

import itertools

import numpy as np

from clutter_shape.objects.categories import Symmetry
from clutter_shape.pose.symmetry import rotation_error


def _signed_permutations() -> np.ndarray:
    """(24, 3, 3) the proper rotations that map the axes onto the axes."""
    out = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            matrix = np.zeros((3, 3))
            matrix[list(order), range(3)] = signs
            if np.linalg.det(matrix) > 0:
                out.append(matrix)
    return np.stack(out)


SIGNED_PERMUTATIONS = _signed_permutations()


def principal_axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) proper rotation whose columns are the points' principal directions, largest
    spread first."""
    centred = points - points.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axes = vectors[:, ::-1].copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return axes


def upright(points: np.ndarray) -> np.ndarray:
    """(4, 3, 3) rotations with canonical z up or down and x along the footprint's long side."""
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    _, vectors = np.linalg.eigh(xy.T @ xy)
    long = np.array([*vectors[:, -1], 0.0])
    out = []
    for z in (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])):
        for x in (long, -long):
            out.append(np.stack([x, np.cross(z, x), z], axis=1))
    return np.stack(out)


def rotation_hypotheses(
    points: np.ndarray, symmetry: Symmetry, extra: np.ndarray | None = None, tolerance: float = 1.0
) -> np.ndarray:
    """(H, 3, 3) starting rotations of an instance's observed ``points`` (n, 3), ``extra``
    (m, 3, 3) first, without two that the ``symmetry`` makes the same (within ``tolerance``
    degrees)."""
    candidates = [] if extra is None else list(extra)
    candidates += list(principal_axes(points) @ SIGNED_PERMUTATIONS)
    candidates += list(upright(points))
    kept: list[np.ndarray] = []
    for rotation in candidates:
        if (
            not kept
            or rotation_error(np.stack(kept), np.broadcast_to(rotation, (len(kept), 3, 3)), symmetry).min() > tolerance
        ):
            kept.append(rotation)
    return np.stack(kept)
