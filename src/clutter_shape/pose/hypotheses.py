"""Starting rotations for the pose fit of one instance (``pose.joint_fit``).

The fit converges from about 15-20 degrees away, so the starts must come that close to the
truth: the principal axes of the observed points, each canonical axis on each of them with
either sign (the 24 proper signed permutations: an elongated or flat object's axes are
among them, up to the partial view's tilt); upright and upside down with x along the
footprint's long side (a pile holds many standing cans, cups and mugs); and whatever
``extra`` rotations are given (the network's, and optionally the network's turned onto each
of its own axes: a network that finds an object's axes but mixes up their directions, a
mug's handle or a bottle's cap, is one of those turns from the truth). Starts that the
instance's group makes the same are kept once.
"""

from __future__ import annotations

import numpy as np

from clutter_shape.geometry.revolution import axis_of_revolution, estimated_normals
from clutter_shape.objects.symmetry import SIGNED_PERMUTATIONS, SymmetryGroup

REVOLUTION_TURNS = 8
"""Starts about an axis of revolution: every 45 degrees, inside the fit's 15-20 degree basin
from the nearest."""
ROLL_TURNS = 12
"""Starts about a banana's chord: every 30 degrees, since the fit's basin about that axis
is narrower (the cross-section is nearly round; only the bend turns it)."""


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


def about_revolution_axis(points: np.ndarray, turns: int = REVOLUTION_TURNS) -> np.ndarray:
    """(2 turns, 3, 3) rotations with canonical z along the axis of revolution that the
    points' estimated normals meet (``geometry.revolution``; a partial view of a can, a cup
    or a mug's body is enough), either way, turned about it in ``turns`` even steps."""
    axis, _ = axis_of_revolution(points, estimated_normals(points))
    return turns_about(axis, 2, turns)


def about_long_axis(points: np.ndarray, turns: int = ROLL_TURNS) -> np.ndarray:
    """(2 turns, 3, 3) rotations with canonical x along the points' longest principal
    direction (a banana's chord), either way, rolled about it in ``turns`` even steps: the
    roll that puts the bend's convex side on y is what a partial banana leaves open."""
    return turns_about(principal_axes(points)[:, 0], 0, turns)


def turns_about(axis: np.ndarray, column: int, turns: int) -> np.ndarray:
    """(2 turns, 3, 3) proper rotations whose canonical axis ``column`` (0 x, 2 z) lies along
    ``axis`` (3,), either way, turned about it in ``turns`` even steps."""
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    out = []
    for along in (axis, -axis):
        first = helper - (helper @ along) * along
        first /= np.linalg.norm(first)
        second = np.cross(along, first)
        for angle in np.arange(turns) * 2 * np.pi / turns:
            u = np.cos(angle) * first + np.sin(angle) * second
            if column == 2:  # z along the axis, x = u
                out.append(np.stack([u, np.cross(along, u), along], axis=1))
            else:  # x along the axis, y = u
                out.append(np.stack([along, u, np.cross(along, u)], axis=1))
    return np.stack(out)


def rotation_hypotheses(
    points: np.ndarray,
    group: SymmetryGroup,
    extra: np.ndarray | None = None,
    tolerance: float = 1.0,
    revolution: bool = False,
    roll: bool = False,
) -> np.ndarray:
    """(H, 3, 3) starting rotations of an instance's observed ``points`` (n, 3), ``extra``
    (m, 3, 3) first, without two that the ``group`` makes the same (within ``tolerance``
    degrees); with ``revolution``, also about the points' axis of revolution, with ``roll``
    about their longest principal direction."""
    candidates = [] if extra is None else list(extra)
    candidates += list(principal_axes(points) @ SIGNED_PERMUTATIONS)
    candidates += list(upright(points))
    if revolution and len(points) >= 12:
        candidates += list(about_revolution_axis(points))
    if roll and len(points) >= 3:
        candidates += list(about_long_axis(points))
    stacked = np.stack(candidates)
    return stacked[group.distinct(stacked, tolerance)]
