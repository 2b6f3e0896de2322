"""The canonical object frame, version 2 (spec section 1), computed from a surface alone.

Every axis is fixed by the object's geometry, so that a category-level estimator can find
it from what it sees: a box's z is its shortest side, a can's z its axis of revolution, a
banana's x the chord between its tips. What the surface cannot fix (a can's turn about its
axis, the sign of a box's axes) is forgiven by the category's symmetry group
(:mod:`clutter_shape.objects.symmetry`). The per-category rules, one ``FrameRule`` each:

- ``flat_box`` (box): the tightest oriented box, x >= y >= z;
- ``tall_box``: the tightest oriented box, z >= x >= y;
- ``revolution`` (can): the axis of revolution, either sense;
- ``long_axis`` (marker): the principal axis of largest spread, either sense;
- ``opening`` (cup, bowl): the axis of revolution, towards the opening;
- ``bottle``: the long side of the tightest box, towards the narrow (cap) end; x the
  wider horizontal side;
- ``pear``: the principal axis of largest spread, towards the narrow end; x towards the
  convex side of the centre line's bend;
- ``banana``: x the chord from tip to tip, y in the bend's plane towards its convex side,
  z = x × y;
- ``mug``: the axis of the body, towards the opening; x towards the handle;
- ``principal`` (fruit): the principal axes, x >= y >= z.

The axis of revolution is the line that every surface normal meets (Pottmann and Randrup
1998, ``geometry.revolution``): a least-squares line complex, robustly re-weighted so a mug's
handle does not tilt it.

The origin is the centre of the bounding box in the frame. The built-in library stores
these transforms (``tools/build_ycb_library.py``); generated meshes and user libraries
compute them when they are made or loaded, with this same code. Box-cage deformations
act in this frame and are drawn so that the deformed surface keeps it
(:func:`frame_rules_hold`).
"""

from __future__ import annotations

import numpy as np
import trimesh

from clutter_shape.geometry.revolution import axis_of_revolution
from clutter_shape.objects.categories import FrameRule, get_category

FRAME_VERSION = 2
"""The frame definition of datasets written as ``clutter-shape/2``."""

SAMPLE_FACES = 6000
"""Faces a frame is computed from: a larger mesh is thinned to about this many (by a
fixed stride, so the result is deterministic), which keeps a frame to milliseconds."""
OPENING_RADIUS = 0.3
"""Faces within this share of the largest distance from a container's axis are its bottom."""
HANDLE_SAMPLES = 20_000
HANDLE_BINS = 72
"""Directions about a mug's axis (5 degrees each) in which its reach is compared."""
TIP_ITERATIONS = 3
CENTRE_SLICES = 12
"""Slices across a banana's chord whose centroids trace its centre line."""
END_SLICE = 0.15
"""Share of the length at each end whose width tells a narrow end from a wide one."""
BOTTOM_SLICE = 0.04
"""Share of a mug's height at its bottom, below any handle, whose middle is its axis."""


class _Surface:
    """Area-weighted face centres and normals of a mesh (thinned to ``SAMPLE_FACES``)."""

    def __init__(self, mesh: trimesh.Trimesh):
        stride = max(1, len(mesh.faces) // SAMPLE_FACES)
        keep = slice(None, None, stride)
        self.vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self.centres = np.asarray(mesh.triangles_center[keep], dtype=np.float64)
        self.normals = np.asarray(mesh.face_normals[keep], dtype=np.float64)
        area = np.asarray(mesh.area_faces[keep], dtype=np.float64)
        self.weights = area / area.sum()
        self.centroid = self.weights @ self.centres

    def principal_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues (3,) descending and eigenvectors (3, 3) as rows of the weighted covariance."""
        diff = self.centres - self.centroid
        cov = (diff * self.weights[:, None]).T @ diff
        values, vectors = np.linalg.eigh(cov)
        return values[::-1], vectors[:, ::-1].T


def revolution_axis(surface: _Surface) -> tuple[np.ndarray, np.ndarray]:
    """The axis of revolution (unit direction (3,), a point on it (3,)) of a surface: the line
    its face normals meet (``geometry.revolution``), faces weighted by their area."""
    return axis_of_revolution(surface.centres, surface.normals, surface.weights)


def _complete(z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rows (x, y, z) of a right-handed frame with ``z`` and x as close to ``x_hint`` as
    is perpendicular to z."""
    z = z / np.linalg.norm(z)
    x = x_hint - (x_hint @ z) * z
    if np.linalg.norm(x) < 1e-9:
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = helper - (helper @ z) * z
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _footprint_x(surface: _Surface, z: np.ndarray) -> np.ndarray:
    """The long side of the tightest rectangle around the vertices seen along ``z``."""
    rows = _complete(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    flat = surface.vertices @ rows[:2].T
    to_rect, rect_extent = trimesh.bounds.oriented_bounds_2D(flat)
    angle = np.arctan2(to_rect[1, 0], to_rect[0, 0])
    if rect_extent[1] > rect_extent[0]:
        angle += np.pi / 2
    return np.cos(angle) * rows[0] - np.sin(angle) * rows[1]


def _reach_sign(surface: _Surface, axis: np.ndarray) -> float:
    """+1 where the bounding box along ``axis`` reaches further past the surface centroid
    than against it: a deterministic sense for an axis whose sense the group forgives."""
    along = surface.vertices @ axis
    centre = 0.5 * (along.min() + along.max())
    return 1.0 if centre - surface.centroid @ axis >= 0 else -1.0


def _opening_sign(surface: _Surface, axis: np.ndarray, point: np.ndarray) -> float:
    """+1 when a container opens towards +``axis``: the surface near its axis line is the
    bottom (inside and out), so it lies at the closed end of the bounding box."""
    offsets = surface.centres - point
    along = offsets @ axis
    radial = np.linalg.norm(offsets - np.outer(along, axis), axis=1)
    near = radial <= OPENING_RADIUS * radial.max()
    if not near.any():
        return _reach_sign(surface, axis)
    low, high = along.min(), along.max()
    bottom = surface.weights[near] @ along[near] / surface.weights[near].sum()
    return 1.0 if bottom <= 0.5 * (low + high) else -1.0


def _narrow_end_sign(surface: _Surface, axis: np.ndarray) -> float:
    """+1 when the end of the surface towards +``axis`` is the narrower one: the area-weighted
    mean distance from the axis line in the last ``END_SLICE`` of each end."""
    along = surface.centres @ axis
    low, high = along.min(), along.max()
    length = high - low
    radial = surface.centres - surface.centroid
    radial = radial - np.outer(radial @ axis, axis)
    distance = np.linalg.norm(radial, axis=1)
    widths = []
    for inside in (along <= low + END_SLICE * length, along >= high - END_SLICE * length):
        w = surface.weights[inside]
        widths.append(float(w @ distance[inside] / max(w.sum(), 1e-12)))
    return 1.0 if widths[1] <= widths[0] else -1.0


def _signed(axis: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``axis`` turned to agree with ``up`` (a free sense: the mesh's own up decides)."""
    return axis if axis @ up >= 0 else -axis


def _box_rows(surface: _Surface, mesh: trimesh.Trimesh, order: tuple[int, int, int], up: np.ndarray) -> np.ndarray:
    """The tightest oriented box's axes, ``order`` naming which sorted side (0 longest)
    becomes x, y and z; senses free (the ``box`` group), made to agree with ``up``."""
    to_box, extents = trimesh.bounds.oriented_bounds(mesh)
    axes = to_box[:3, :3]  # rows: box axes in mesh coordinates
    by_size = np.argsort(-extents, kind="stable")
    x, z = axes[by_size[order[0]]], axes[by_size[order[2]]]
    z = _signed(z, up)
    x = x * _reach_sign(surface, x)
    return _complete(z, x)


def _banana_rows(surface: _Surface) -> np.ndarray:
    """x the chord between the tips (the vertices furthest along it, found by iterating from
    the principal axis); z normal to the plane of the centre line (the vertex centroids of
    slices across x, which a stretch along the frame's axes keeps in their plane); y = z × x,
    turned towards the convex side (where the middle of the centre line bulges)."""
    _, axes = surface.principal_axes()
    x = axes[0]
    count = max(3, len(surface.vertices) // 100)
    for _ in range(TIP_ITERATIONS):
        order = np.argsort(surface.vertices @ x)
        tip_low = surface.vertices[order[:count]].mean(axis=0)
        tip_high = surface.vertices[order[-count:]].mean(axis=0)
        x = (tip_high - tip_low) / np.linalg.norm(tip_high - tip_low)
    order = np.argsort(surface.vertices @ x)
    centre_line = np.stack([surface.vertices[part].mean(axis=0) for part in np.array_split(order, CENTRE_SLICES)])
    across = centre_line - centre_line.mean(axis=0)
    across -= np.outer(across @ x, x)
    y = np.linalg.eigh(across.T @ across)[1][:, -1]
    middle = centre_line[CENTRE_SLICES // 3 : -(CENTRE_SLICES // 3)].mean(axis=0)
    ends = 0.5 * (centre_line[0] + centre_line[-1])
    y = y if y @ (middle - ends) >= 0 else -y
    x = x * _reach_sign(surface, x)  # the sense of the chord is free (the flip_y group)
    return np.stack([x, y, np.cross(x, y)])


def _bend_x(surface: _Surface, z: np.ndarray) -> np.ndarray:
    """Towards the convex side of the centre line's bend about ``z``: the curvature of a
    quadratic fit of the face centres' offsets from the axis against their height."""
    rows = _complete(z, _footprint_x(surface, z))
    local = (surface.centres - surface.centroid) @ rows.T
    height = local[:, 2]
    design = np.stack([height**2, height, np.ones_like(height)], axis=1) * np.sqrt(surface.weights)[:, None]
    coefficients = np.linalg.lstsq(design, local[:, :2] * np.sqrt(surface.weights)[:, None], rcond=None)[0]
    curl = coefficients[0]  # where the ends turn to; the middle bulges the other way
    if np.linalg.norm(curl) * (0.5 * np.ptp(height)) ** 2 < 1e-3:
        return rows[0]
    return -(curl[0] * rows[0] + curl[1] * rows[1])


def _mug_rows(surface: _Surface, mesh: trimesh.Trimesh) -> np.ndarray:
    """The body's axis towards the opening; x where the surface reaches furthest past the
    axis compared with the opposite side: a body, round or stretched to an ellipse, reaches
    as far both ways, its handle one way only."""
    axis, point = revolution_axis(surface)
    axis = axis * _opening_sign(surface, axis, point)
    rows = _complete(axis, np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    # Dense, evenly spread samples: a coarse mesh leaves directions without a vertex at its rim.
    samples, _ = trimesh.sample.sample_surface(mesh, HANDLE_SAMPLES, seed=0)
    local = np.asarray(samples, dtype=np.float64) @ rows.T
    # The body's centre: midway across its bottom, which no handle reaches.
    bottom = local[local[:, 2] <= local[:, 2].min() + BOTTOM_SLICE * np.ptp(local[:, 2])]
    offsets = local[:, :2] - 0.5 * (bottom[:, :2].min(axis=0) + bottom[:, :2].max(axis=0))
    angle = np.arctan2(offsets[:, 1], offsets[:, 0])
    bins = np.floor((angle + np.pi) / (2 * np.pi) * HANDLE_BINS).astype(np.int64) % HANDLE_BINS
    reach = np.zeros(HANDLE_BINS)
    np.maximum.at(reach, bins, np.linalg.norm(offsets, axis=1))
    excess = np.maximum(reach - np.roll(reach, HANDLE_BINS // 2), 0.0) ** 2
    centres = (np.arange(HANDLE_BINS) + 0.5) / HANDLE_BINS * 2 * np.pi - np.pi
    direction = excess @ np.stack([np.cos(centres), np.sin(centres)], axis=1)
    return _complete(axis, direction[0] * rows[0] + direction[1] * rows[1])


def canonical_rotation(mesh: trimesh.Trimesh, rule: FrameRule, up: np.ndarray | None = None) -> np.ndarray:
    """R_canon_from_mesh (3, 3): its rows are the canonical x, y and z axes in the mesh's frame.

    ``up`` (3,), default the mesh's +z, only settles the senses the category leaves free
    (a can's, a box's), so a scan standing on its turntable keeps its z up where it may.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    surface = _Surface(mesh)
    if rule == "flat_box":
        return _box_rows(surface, mesh, (0, 1, 2), up)
    if rule == "tall_box":
        return _box_rows(surface, mesh, (1, 2, 0), up)
    if rule == "bottle":
        rows = _box_rows(surface, mesh, (1, 2, 0), up)
        z = rows[2] * _narrow_end_sign(surface, rows[2])
        return _complete(z, rows[0] * _reach_sign(surface, rows[0]))
    if rule == "banana":
        return _banana_rows(surface)
    if rule == "mug":
        return _mug_rows(surface, mesh)
    if rule in ("revolution", "opening"):
        axis, point = revolution_axis(surface)
        axis = axis * _opening_sign(surface, axis, point) if rule == "opening" else _signed(axis, up)
        x = _footprint_x(surface, axis)
        return _complete(axis, x * _reach_sign(surface, x))
    _, axes = surface.principal_axes()
    if rule == "long_axis":
        z = _signed(axes[0], up)
        x = _footprint_x(surface, z)
        return _complete(z, x * _reach_sign(surface, x))
    if rule == "pear":
        z = axes[0] * _narrow_end_sign(surface, axes[0])
        return _complete(z, _bend_x(surface, z))
    if rule == "principal":
        z = _signed(axes[2], up)
        x = axes[0] * _reach_sign(surface, axes[0])
        return _complete(z, x)
    raise ValueError(f"unknown frame rule {rule!r}")


def axis_spread(mesh: trimesh.Trimesh) -> np.ndarray:
    """(3,) the area-weighted variance of a surface along x, y and z: the principal spreads
    when the mesh is in its canonical frame."""
    surface = _Surface(mesh)
    diff = surface.centres - surface.centroid
    return surface.weights @ diff**2


def canonical_transform(mesh: trimesh.Trimesh, category: str, up: np.ndarray | None = None) -> np.ndarray:
    """T_canon_from_mesh (4, 4) float64 that puts ``mesh`` (metres, its own frame) in the
    category's canonical frame, version 2, origin at the centre of its bounding box there."""
    rotation = canonical_rotation(mesh, get_category(category).frame, up)
    vertices = np.asarray(mesh.vertices, dtype=np.float64) @ rotation.T
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = -0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    return transform


def frame_rules_hold(category: str, extent: np.ndarray, spread: np.ndarray | None = None) -> bool:
    """Whether a shape in its canonical frame keeps the orderings its frame rule names: what
    the simulator checks before it accepts a box-cage deformation (a box stretched until its
    y outgrows its x would have another frame). ``extent`` (3,): the bounding-box size;
    ``spread`` (3,): the surface's variances along the axes (:func:`axis_spread`), which the
    ``principal`` rule (fruit) orders; without it that rule is not checked."""
    ex, ey, ez = (float(e) for e in extent)
    rule = get_category(category).frame
    if rule == "principal":
        return spread is None or bool(spread[0] >= spread[1] >= spread[2])
    if rule == "flat_box":
        return ex >= ey >= ez
    if rule in ("tall_box", "bottle"):
        return ez >= ex >= ey
    if rule in ("long_axis", "pear"):
        return ez >= max(ex, ey)
    if rule == "banana":
        return ex >= max(ey, ez)
    return True
