"""The coarse object categories, fixed for the whole project.

The index of a category in :data:`CATEGORIES` is its category id everywhere (the
``categories`` list of ``dataset.json``, segmentation files, metrics). Append new
categories at the end only: reordering changes the meaning of every stored id.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from clutter_shape.errors import ClutterShapeError

Symmetry = Literal["none", "box", "axial", "axial_flip", "flip_y", "sphere"]
"""A category's symmetry group in its canonical frame (spec section 4, "Pose error"):
``none``; ``box``: the identity and the turns by 180 degrees about x, y and z, plus, per
instance, the quarter turns between sides of nearly equal length; ``axial``: every rotation
about z (the opening or the cap tells up from down); ``axial_flip``: every rotation about z
and the flip about x (can, marker); ``flip_y``: the identity and the turn about y (a banana's
tips look alike); ``sphere``: every rotation (fruit). A mug's group is ``none`` while its
handle is seen and ``axial`` when it is not (:func:`clutter_shape.objects.symmetry.instance_group`).
Pose losses, the pose search and the metrics all read it."""
FrameRule = Literal[
    "flat_box", "tall_box", "revolution", "long_axis", "opening", "bottle", "pear", "banana", "mug", "principal"
]
"""How the canonical frame (version 2) is found from the surface: :mod:`clutter_shape.objects.canonical`."""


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
    frame: FrameRule
    """The rule of the canonical frame, version 2 (spec section 1's table)."""
    symmetry: Symmetry = "none"
    """The symmetry group the pose metrics and the pose network's loss use (``Symmetry``)."""


CATEGORIES: tuple[Category, ...] = (
    Category("box", symmetric=False, concave=False, frame="flat_box", symmetry="box"),
    Category("tall_box", symmetric=False, concave=False, frame="tall_box", symmetry="box"),
    Category("can", symmetric=True, concave=False, frame="revolution", symmetry="axial_flip"),
    Category("bottle", symmetric=False, concave=False, frame="bottle", symmetry="axial"),
    Category("marker", symmetric=True, concave=False, frame="long_axis", symmetry="axial_flip"),
    Category("banana", symmetric=False, concave=False, frame="banana", symmetry="flip_y"),
    Category("pear", symmetric=False, concave=False, frame="pear", symmetry="axial"),
    Category("fruit", symmetric=True, concave=False, frame="principal", symmetry="sphere"),
    Category("mug", symmetric=False, concave=True, frame="mug", symmetry="none"),
    Category("bowl", symmetric=True, concave=True, frame="opening", symmetry="axial"),
    Category("cup", symmetric=True, concave=True, frame="opening", symmetry="axial"),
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
