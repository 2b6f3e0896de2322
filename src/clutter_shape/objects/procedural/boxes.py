"""Boxes (box, tall_box): sharp, chamfered or rounded cuboids with lids or flaps.

x is the long side of the footprint (``width_ratio`` <= 1 keeps y <= x), z is up.
Lids and flaps are unions with thin slabs that overlap the body, never touch it on a
shared plane, so the boolean result stays a clean manifold.
"""

from __future__ import annotations

import numpy as np
from manifold3d import Manifold

from clutter_shape.objects.procedural.geometry import box, hull, union

_SPHERE = np.array(
    [
        [np.cos(a) * np.sin(b), np.sin(a) * np.sin(b), np.cos(b)]
        for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)
        for b in np.linspace(0.0, np.pi, 7)
    ]
)
"""Unit-sphere points for rounded corners (hull of eight small spheres)."""


def _effective_bevel(size: np.ndarray, edge: int, bevel: float) -> float:
    """The bevel actually cut: none for sharp boxes, at most a quarter of the thinnest side."""
    return 0.0 if edge == 0 else float(min(bevel, 0.25 * size.min()))


def cuboid(size: np.ndarray, edge: int, bevel: float) -> Manifold:
    """A box of ``size`` with its minimum corner at z = 0, centred in x and y.

    edge 0: sharp; 1: 45-degree chamfers of ``bevel``; 2: edges rounded with radius ``bevel``.
    """
    half = 0.5 * size
    bevel = _effective_bevel(size, edge, bevel)
    lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], size[2]])
    if bevel <= 0:
        return box(tuple(lo), tuple(hi))
    if edge == 1:
        corners = []
        for axis in range(3):
            shrink = np.full(3, bevel)
            shrink[axis] = 0.0
            corners.append(
                np.array(np.meshgrid(*[[lo[i] + shrink[i], hi[i] - shrink[i]] for i in range(3)])).reshape(3, -1).T
            )
        return hull(np.concatenate(corners))
    centres = np.array(np.meshgrid(*[[lo[i] + bevel, hi[i] - bevel] for i in range(3)])).reshape(3, -1).T
    return hull((centres[:, None, :] + bevel * _SPHERE[None]).reshape(-1, 3))


def make_box(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    length = p["length"]
    size = np.array([length, length * p["width_ratio"], p["height"]])
    body = cuboid(size, round(p["edge"]), p["bevel"])
    parts = [body]
    half_x, half_y, height = 0.5 * size[0], 0.5 * size[1], size[2]
    if round(p["lid"]) == 1:
        # A shallow lid over the top: slightly larger footprint, a little higher than the body.
        depth = min(p["lid_depth"], 0.5 * height)
        grow = p["lid_overhang"]
        lid_size = np.array([size[0] + 2 * grow, size[1] + 2 * grow, depth + 0.0008])
        lid = cuboid(lid_size, round(p["edge"]), 0.5 * p["bevel"]).translate((0.0, 0.0, height - depth))
        parts.append(lid)
    else:
        # Flaps: thin boards standing up along the long top edges, set 0.4 mm in from the sides.
        # Inset by the bevel so each flap stands on the flat part of the top.
        thickness = 0.0015
        inset = max(0.0004, _effective_bevel(size, round(p["edge"]), p["bevel"]))
        for side in (1.0, -1.0)[: round(p["flaps"])]:
            y_out = side * (half_y - inset)
            y_in = y_out - side * thickness
            lo = (-(half_x - inset), min(y_in, y_out), height - 0.002)
            hi = (half_x - inset, max(y_in, y_out), height + p["flap_height"])
            parts.append(box(lo, hi))
    return union(*parts), None
