"""The coarse object categories, fixed for the whole project.

The index of a category in :data:`CATEGORIES` is its category id everywhere (the
``categories`` list of ``dataset.json``, segmentation files, metrics). Append new
categories at the end only: reordering changes the meaning of every stored id.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from clutter_shape.errors import ClutterShapeError

UpRule = Literal["mesh_z", "longest"]
Symmetry = Literal["none", "box", "axial", "axial_flip"]
"""A category's symmetry group in its canonical frame (spec section 4, "Pose error"):
``none``; ``box``: the identity and the three turns by 180 degrees about x, y and z (a box's
canonical frame has free signs); ``axial``: every rotation about z (bowl and cup: their
opening tells up from down); ``axial_flip``: every rotation about z and the flip about x
(can, marker, fruit: up and down look alike). Pose losses and metrics both read it."""
XRule = Literal["footprint", "handle", "arc"]


@dataclass(frozen=True)
class Category:
    """One coarse category and the geometric facts later stages rely on."""

    name: str
    """Lower-case name, as written in every file."""
    symmetric: bool
    """Rotationally symmetric about the canonical z axis (can, cup, ...). Such
    instances get alpha_x = alpha_y, and box-IoU metrics take the best rotation."""
    concave: bool
    """Needs a convex decomposition for collisions (mug, bowl, cup): a single convex
    hull would fill the opening and objects would rest on an invisible lid."""
    up: UpRule = "mesh_z"
    """How the canonical z axis is found: ``mesh_z`` keeps the model's own up axis
    (YCB scans stand on a turntable, so their z is the natural up); ``longest`` uses
    the principal axis of largest extent (the symmetry axis of a marker)."""
    symmetry: Symmetry = "none"
    """The symmetry group the pose metrics and the pose network's loss use (``Symmetry``)."""
    x_axis: XRule = "footprint"
    """How the canonical x axis is found: ``footprint`` takes the long side of the
    tightest rectangle around the footprint; ``handle`` points at the footprint point
    farthest from the vertical axis through the centroid (a mug's handle); ``arc``: the
    footprint's long side, turned so the bend's convex side faces +y (a banana's back: its
    stem and tip barely differ, so the reach rule would pick a side at random)."""


CATEGORIES: tuple[Category, ...] = (
    Category("box", symmetric=False, concave=False, symmetry="box"),
    Category("tall_box", symmetric=False, concave=False, symmetry="box"),
    Category("can", symmetric=True, concave=False, symmetry="axial_flip"),
    Category("bottle", symmetric=False, concave=False),
    Category("marker", symmetric=True, concave=False, up="longest", symmetry="axial_flip"),
    Category("banana", symmetric=False, concave=False, x_axis="arc"),
    Category("pear", symmetric=False, concave=False),
    Category("fruit", symmetric=True, concave=False, symmetry="axial_flip"),
    Category("mug", symmetric=False, concave=True, x_axis="handle"),
    Category("bowl", symmetric=True, concave=True, symmetry="axial"),
    Category("cup", symmetric=True, concave=True, symmetry="axial"),
)

CATEGORY_NAMES: tuple[str, ...] = tuple(c.name for c in CATEGORIES)


def category_id(name: str) -> int:
    """Index of ``name`` in :data:`CATEGORIES`; raises ClutterShapeError if unknown."""
    try:
        return CATEGORY_NAMES.index(name)
    except ValueError:
        raise ClutterShapeError(f"unknown category {name!r}; known categories: {', '.join(CATEGORY_NAMES)}") from None


def get_category(name: str) -> Category:
    """The :class:`Category` called ``name``; raises ClutterShapeError if unknown."""
    return CATEGORIES[category_id(name)]
