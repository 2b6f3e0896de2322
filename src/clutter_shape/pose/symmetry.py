"""Rotation errors under a category's symmetry group (spec section 4, "Pose error").

The error of a predicted rotation is the smallest angle of R_pred^T R_gt S over the group's
elements S: a can turned about its axis is not wrong, a mug turned about its axis is. For
the groups with every rotation about z the minimum has a closed form, the angle between the
two z axes (min over theta of the angle of Q Rz(theta) is the angle between Q z and z), so
no sampling error enters the metric; the discrete elements (``symmetry_rotations``) serve
the training losses, which need explicit candidates.
"""

from __future__ import annotations

import numpy as np

from clutter_shape.geometry.transforms import rotation_z
from clutter_shape.objects.categories import Symmetry

TURN_X = np.diag([1.0, -1.0, -1.0])
TURN_Y = np.diag([-1.0, 1.0, -1.0])
TURN_Z = np.diag([-1.0, -1.0, 1.0])
"""The turns by 180 degrees about x, y and z."""


def symmetry_rotations(symmetry: Symmetry, steps: int = 12) -> np.ndarray:
    """(G, 3, 3) elements S of the group (canonical frame): R S shows the same object as R.
    Groups with every rotation about z are sampled at ``steps`` angles."""
    if symmetry == "none":
        return np.eye(3)[None]
    if symmetry == "box":
        return np.stack([np.eye(3), TURN_X, TURN_Y, TURN_Z])
    turns = np.stack([rotation_z(2 * np.pi * k / steps) for k in range(steps)])
    if symmetry == "axial":
        return turns
    if symmetry == "axial_flip":
        return np.concatenate([turns, turns @ TURN_X])
    raise ValueError(f"unknown symmetry {symmetry!r}")


def rotation_angle(rotation: np.ndarray) -> np.ndarray:
    """Angle (degrees) of each rotation of (..., 3, 3)."""
    cosine = (np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def rotation_error(predicted: np.ndarray, truth: np.ndarray, symmetry: Symmetry) -> np.ndarray:
    """Degrees between predicted and true rotations ((3, 3) or (n, 3, 3) each), the smallest
    over the symmetry group: a float array of shape (n,) (or () for single rotations)."""
    predicted, truth = np.asarray(predicted, dtype=np.float64), np.asarray(truth, dtype=np.float64)
    if symmetry in ("axial", "axial_flip"):
        cosine = np.einsum("...i,...i->...", predicted[..., :, 2], truth[..., :, 2])
        if symmetry == "axial_flip":
            cosine = np.abs(cosine)
        return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    relative = np.swapaxes(predicted, -1, -2) @ truth
    group = symmetry_rotations(symmetry)
    return rotation_angle(relative[..., None, :, :] @ group).min(axis=-1)
