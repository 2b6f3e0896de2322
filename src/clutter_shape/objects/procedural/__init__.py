"""Procedural objects: one parametric generator per category, in the canonical frame.

Every generator returns a watertight solid (metres) near its canonical frame (z up or
along the symmetry axis); this module puts it in the frame its surface defines (frames
version 2, :mod:`clutter_shape.objects.canonical`), centred on its bounding box, refines
long edges so the per-vertex UVs follow the surface, and adds a texture drawn from one
category-blind distribution. Concave categories (mug, bowl, cup) also return convex
collision pieces built from their known structure, so no V-HACD run is needed.

Parameter ranges are data (``ranges.json``), with train and held-out intervals; see
:mod:`clutter_shape.objects.procedural.ranges`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
from manifold3d import Manifold
from PIL import Image

from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.objects.canonical import canonical_transform
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.procedural.bottles import make_bottle, make_can, make_marker
from clutter_shape.objects.procedural.boxes import make_box
from clutter_shape.objects.procedural.containers import make_bowl, make_cup, make_mug
from clutter_shape.objects.procedural.geometry import to_arrays
from clutter_shape.objects.procedural.organic import make_banana, make_fruit, make_pear
from clutter_shape.objects.procedural.ranges import ParameterRange, ParameterRanges, load_ranges
from clutter_shape.objects.procedural.texture import cylindrical_uv, make_texture

__all__ = [
    "PROCEDURAL_CATEGORIES",
    "ParameterRange",
    "ParameterRanges",
    "ProceduralMesh",
    "generate",
    "load_ranges",
    "sample_parameters",
]

Generator = Callable[[dict[str, float], np.random.Generator], tuple[Manifold, list[np.ndarray] | None]]

_GENERATORS: dict[str, tuple[Generator, int]] = {
    # category: (generator, axis of the cylindrical UV map)
    "box": (make_box, 2),
    "tall_box": (make_box, 2),
    "can": (make_can, 2),
    "bottle": (make_bottle, 2),
    "marker": (make_marker, 2),
    "banana": (make_banana, 0),
    "pear": (make_pear, 0),
    "fruit": (make_fruit, 2),
    "mug": (make_mug, 2),
    "bowl": (make_bowl, 2),
    "cup": (make_cup, 2),
}

PROCEDURAL_CATEGORIES: tuple[str, ...] = tuple(name for name in CATEGORY_NAMES if name in _GENERATORS)

EDGE_DIVISIONS = 16
"""Long edges are split to at most (largest extent / 16), so a cylindrical UV map,
interpolated linearly inside each triangle, does not distort visibly."""


@dataclass(frozen=True)
class ProceduralMesh:
    """A generated object in its canonical frame.

    ``vertices`` may repeat positions: vertices of faces that cross the texture seam
    are duplicated with their own u. Weld by position for geometry (watertight).
    """

    vertices: np.ndarray
    """(n, 3) float64, metres, bounding-box centre at the origin."""
    faces: np.ndarray
    """(m, 3) int64, counter-clockwise seen from outside."""
    uv: np.ndarray
    """(n, 2) float64 texture coordinates in [0, 1] (v = 0 is the image's first row)."""
    texture: Image.Image
    """RGB texture image."""
    pieces: list[np.ndarray] | None
    """Convex collision pieces as (k, 3) float64 point sets (take each one's hull), in
    the same frame as ``vertices``; None for convex categories (use the convex hull)."""


def _closed(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Every directed edge once and its reverse once: closed and consistently wound."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = np.int64(len(vertices))
    keys = directed[:, 0] * n + directed[:, 1]
    if len(np.unique(keys)) != len(keys):
        return False
    return bool(np.isin(directed[:, 1] * n + directed[:, 0], keys).all())


def _refined(solid: Manifold) -> tuple[np.ndarray, np.ndarray]:
    """The solid's triangles with long edges split (for the UV map), welded by position.

    manifold3d's refinement can leave two vertices at one position next to a sliver
    triangle; welding by position collapses them and drops the degenerate faces. If the
    result were not closed, the unrefined (always closed) mesh is returned instead.
    """
    box = solid.bounding_box()
    longest = max(box[3] - box[0], box[4] - box[1], box[5] - box[2])
    vertices, faces = to_arrays(solid.refine_to_length(float(longest) / EDGE_DIVISIONS))
    unique, inverse = np.unique(vertices, axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    faces = faces[keep]
    if _closed(unique, faces):
        return unique, faces
    return to_arrays(solid)


def _check_category(category: str) -> None:
    if category not in _GENERATORS:
        raise ClutterShapeError(
            f"no procedural generator for category {category!r}; known: {', '.join(PROCEDURAL_CATEGORIES)}"
        )


def sample_parameters(
    category: str, rng: np.random.Generator, held_out: bool, ranges: dict[str, ParameterRanges] | None = None
) -> dict[str, float]:
    """Draw generator parameters for ``category`` from its train or held-out ranges."""
    _check_category(category)
    ranges = load_ranges() if ranges is None else ranges
    if category not in ranges:
        raise ClutterShapeError(f"parameter ranges have no entry for category {category!r}")
    return ranges[category].sample(rng, held_out)


def generate(category: str, params: dict[str, float], seed: int) -> ProceduralMesh:
    """Build one textured object; deterministic in (category, params, seed).

    The seed drives two independent streams: the texture (category-blind) and the
    shape noise of organic categories.
    """
    _check_category(category)
    expected = set(load_ranges()[category].names)
    given = set(params)
    if given != expected:
        missing, unknown = sorted(expected - given), sorted(given - expected)
        raise ClutterShapeError(
            f"parameters of {category}: missing {', '.join(missing) or 'none'}; unknown {', '.join(unknown) or 'none'}"
        )
    values = {name: float(value) for name, value in params.items()}
    make, uv_axis = _GENERATORS[category]
    solid, pieces = make(values, np.random.default_rng([int(seed), 1]))
    vertices, faces = _refined(solid)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    vertices = vertices - centre
    vertices, faces, uv = cylindrical_uv(vertices, faces, axis=uv_axis)
    # The generators build each solid near its frame; the surface itself fixes it (frames
    # version 2), with the same code that places a YCB scan.
    to_canon = canonical_transform(trimesh.Trimesh(vertices, faces, process=False), category)
    vertices = transform_points(to_canon, vertices)
    if pieces is not None:
        pieces = [transform_points(to_canon, np.asarray(piece, dtype=np.float64) - centre) for piece in pieces]
    texture = make_texture(np.random.default_rng([int(seed), 0]))
    return ProceduralMesh(vertices=vertices, faces=faces, uv=uv, texture=texture, pieces=pieces)
