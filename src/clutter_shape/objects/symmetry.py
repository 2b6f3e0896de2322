"""Symmetry groups of the canonical frames, version 2 (spec section 4, "Pose error").

A category names a kind of group (``Category.symmetry``); an instance's group may depend
on the instance itself: a box's quarter turns exist only between sides of nearly equal
length (a cube has 24 elements, a square section 8, any other box 4), and a mug whose
handle no camera saw is ``axial``. :func:`instance_group` resolves both.

The rotation error of a prediction is the smallest angle of R_pred^T R_gt S over the
group's elements S. For the groups with every rotation about z the minimum has a closed
form, the angle between the z axes (min over theta of the angle of Q Rz(theta) is the angle
between Q z and z), so no sampling error enters the metric; ``sphere`` forgives every
rotation. The discrete elements (``SymmetryGroup.elements``) serve the losses and the pose
search, which need explicit candidates.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from clutter_shape.geometry.box_iou import box_iou, symmetric_box_iou
from clutter_shape.geometry.transforms import rotation_z
from clutter_shape.objects.categories import Symmetry, get_category

TURN_X = np.diag([1.0, -1.0, -1.0])
TURN_Y = np.diag([-1.0, 1.0, -1.0])
TURN_Z = np.diag([-1.0, -1.0, 1.0])
"""The turns by 180 degrees about x, y and z."""

EQUAL_SIDE_MM = 5.0
EQUAL_SIDE_SHARE = 0.05
"""Two sides of a box are alike when their true lengths differ by less than
max(5 mm, 5% of the longer): the quarter turn that swaps them is then in the group."""

AXIAL_STEPS = 12
"""Rotations about z a continuous group is sampled at where candidates are needed."""


def _signed_permutations() -> np.ndarray:
    """(24, 3, 3) every rotation that maps the coordinate axes onto themselves (the cube's group)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            matrix = np.zeros((3, 3))
            matrix[list(perm), range(3)] = signs
            if np.linalg.det(matrix) > 0:
                out.append(matrix)
    return np.stack(out)


SIGNED_PERMUTATIONS = _signed_permutations()


def alike_sides(extent: np.ndarray) -> np.ndarray:
    """(3, 3) bool: which sides of a box of size ``extent`` (3,) the group may swap."""
    extent = np.asarray(extent, dtype=np.float64) * 1000.0
    gap = np.abs(extent[:, None] - extent[None, :])
    return gap < np.maximum(EQUAL_SIDE_MM, EQUAL_SIDE_SHARE * np.maximum(extent[:, None], extent[None, :]))


def box_elements(extent: np.ndarray | None) -> np.ndarray:
    """(G, 3, 3) the ``box`` group of one instance: the signed permutations that only swap
    alike sides (4, 8 or 24 elements); without a size, the identity and the three half turns."""
    if extent is None:
        return np.stack([np.eye(3), TURN_X, TURN_Y, TURN_Z])
    alike = alike_sides(extent)
    candidates = SIGNED_PERMUTATIONS
    maps = np.abs(candidates).argmax(axis=2)  # row i of S takes coordinate maps[i]
    keep = alike[np.arange(3)[None, :], maps].all(axis=1)
    return candidates[keep]


@dataclass(frozen=True, eq=False)
class SymmetryGroup:
    """One instance's symmetry group in its canonical frame."""

    kind: Symmetry
    elements: np.ndarray
    """(G, 3, 3): R S shows the same object as R for each S; the continuous groups
    sampled at ``AXIAL_STEPS`` turns (``sphere``: the 24 axis rotations)."""

    @property
    def continuous_about_z(self) -> bool:
        return self.kind in ("axial", "axial_flip")

    def rotation_error(self, predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
        """Degrees between predicted and true rotations ((3, 3) or (n, 3, 3) each), the
        smallest over the group: shape (n,), or () for single rotations."""
        predicted, truth = np.asarray(predicted, dtype=np.float64), np.asarray(truth, dtype=np.float64)
        if self.kind == "sphere":
            return np.zeros(np.broadcast_shapes(predicted.shape, truth.shape)[:-2])
        if self.continuous_about_z:
            cosine = np.einsum("...i,...i->...", predicted[..., :, 2], truth[..., :, 2])
            if self.kind == "axial_flip":
                cosine = np.abs(cosine)
            return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
        relative = np.swapaxes(predicted, -1, -2) @ truth
        return rotation_angle(relative[..., None, :, :] @ self.elements).min(axis=-1)

    def distinct(
        self,
        rotations: np.ndarray,
        tolerance: float,
        order: Iterable[int] | None = None,
        limit: int | None = None,
        kept: Iterable[int] = (),
    ) -> list[int]:
        """Indices of ``rotations`` (n, 3, 3) taken greedily in ``order`` (default: as given),
        each kept when it is more than ``tolerance`` degrees (under this group) from every
        index kept before it, ``kept`` first; at most ``limit`` indices in all. The starts of
        the pose search and its re-ranked candidates are thinned by this one rule."""
        chosen = list(kept)
        for i in range(len(rotations)) if order is None else order:
            if limit is not None and len(chosen) >= limit:
                break
            if chosen:
                others = rotations[chosen]
                if self.rotation_error(others, np.broadcast_to(rotations[i], others.shape)).min() <= tolerance:
                    continue
            chosen.append(int(i))
        return chosen

    def box_iou(
        self, predicted: np.ndarray, predicted_extent: np.ndarray, truth: np.ndarray, true_extent: np.ndarray
    ) -> float:
        """Exact 3D IoU of two oriented boxes (T_world_obj (4, 4), extent (3,)), the best over
        the group: for the axial groups the best turn of the prediction about its z; for
        ``sphere`` the predicted box in the true orientation, its sides matched to the true
        ones by length."""
        if self.continuous_about_z:
            return float(symmetric_box_iou(predicted, predicted_extent, truth, true_extent))
        if self.kind == "sphere":
            placed = np.array(truth, dtype=np.float64)
            placed[:3, 3] = np.asarray(predicted)[:3, 3]
            matched = np.empty(3)
            matched[np.argsort(-np.asarray(true_extent))] = np.sort(np.asarray(predicted_extent))[::-1]
            return float(box_iou(placed, matched, truth, true_extent))
        return float(box_iou(predicted, predicted_extent, truth, true_extent))


def rotation_angle(rotation: np.ndarray) -> np.ndarray:
    """Angle (degrees) of each rotation of (..., 3, 3)."""
    cosine = (np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def _about_z(steps: int = AXIAL_STEPS) -> np.ndarray:
    return np.stack([rotation_z(2 * np.pi * k / steps) for k in range(steps)])


def group_of_kind(kind: Symmetry, extent: np.ndarray | None = None) -> SymmetryGroup:
    """The group of a kind; ``extent`` (3,) gives a box its quarter turns."""
    if kind == "none":
        elements = np.eye(3)[None]
    elif kind == "box":
        elements = box_elements(extent)
    elif kind == "flip_y":
        elements = np.stack([np.eye(3), TURN_Y])
    elif kind == "axial":
        elements = _about_z()
    elif kind == "axial_flip":
        turns = _about_z()
        elements = np.concatenate([turns, turns @ TURN_X])
    elif kind == "sphere":
        elements = SIGNED_PERMUTATIONS
    else:
        raise ValueError(f"unknown symmetry {kind!r}")
    return SymmetryGroup(kind, elements)


def instance_group(
    category: str, extent: np.ndarray | None = None, handle_visible: bool | None = None
) -> SymmetryGroup:
    """The symmetry group of one instance: the category's, with a box's quarter turns from
    its true ``extent`` (3,) and a mug ``axial`` when ``handle_visible`` is False (unknown,
    None, keeps the category's ``none``: a predictor cannot know what the truth saw)."""
    kind = get_category(category).symmetry
    if category == "mug" and handle_visible is False:
        kind = "axial"
    return group_of_kind(kind, extent if kind == "box" else None)
