"""Shared solid-modelling helpers: every generator builds a manifold3d solid.

manifold3d keeps every intermediate result a closed, consistently oriented 2-manifold
(revolve, extrude, hull and booleans all guarantee it), so the generators never have to
repair a mesh; they only describe shapes. The few surfaces built by hand here (swept
tubes, displaced spheres) are closed grids whose orientation is checked once.
"""

from __future__ import annotations

import numpy as np
from manifold3d import CrossSection, Manifold, Mesh64, OpType

REVOLVE_SEGMENTS = 64
"""Segments around a revolved surface: 64 keeps the chord error below 0.2 mm on a
10 cm bowl, finer than the depth cameras resolve."""


def to_manifold(vertices: np.ndarray, faces: np.ndarray) -> Manifold:
    """A manifold3d solid from a closed triangle mesh (outward winding expected)."""
    mesh = Mesh64(
        vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    solid = Manifold(mesh)
    if solid.status().name != "NoError":
        raise ValueError(f"hand-built mesh is not a manifold: {solid.status()}")
    return solid


def to_arrays(solid: Manifold) -> tuple[np.ndarray, np.ndarray]:
    """(vertices float64, faces int64) of a solid, in double precision."""
    mesh = solid.to_mesh64()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).copy()
    return vertices, faces


def revolve(radius: np.ndarray, height: np.ndarray, segments: int = REVOLVE_SEGMENTS) -> Manifold:
    """Revolve the closed profile polygon (radius, height) about z.

    The profile may touch the axis (radius 0); manifold3d closes the solid there. The
    polygon is made counter-clockwise first, as CrossSection's positive fill expects.
    """
    profile = np.column_stack([np.maximum(radius, 0.0), height]).astype(np.float64)
    x, y = profile[:, 0], profile[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
        profile = profile[::-1]
    return Manifold.revolve(CrossSection([profile]), segments)


def union(*solids: Manifold) -> Manifold:
    return Manifold.batch_boolean(list(solids), OpType.Add)


def difference(solid: Manifold, *tools: Manifold) -> Manifold:
    return Manifold.batch_boolean([solid, *tools], OpType.Subtract)


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Manifold:
    """The axis-aligned box [lo, hi]."""
    lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return Manifold.cube(tuple(hi_a - lo_a)).translate(tuple(lo_a))


def hull(points: np.ndarray) -> Manifold:
    return Manifold.hull_points(np.ascontiguousarray(points, dtype=np.float64))


def superellipse(a: float, b: float, exponent: float, n: int = 64) -> np.ndarray:
    """(n, 2) points of |x/a|^e + |y/b|^e = 1: an ellipse at e = 2, a rounded rectangle
    as e grows (detergent-bottle and box-like footprints)."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    power = 2.0 / exponent
    return np.column_stack([a * np.sign(c) * np.abs(c) ** power, b * np.sign(s) * np.abs(s) ** power])


def tube(centres: np.ndarray, normals: np.ndarray, binormals: np.ndarray, section: np.ndarray) -> Manifold:
    """A closed sweep of a 2-D cross-section along a polyline, with flat end caps.

    Parameters
    ----------
    centres : (n, 3) points along the path.
    normals, binormals : (n, 3) unit vectors spanning each cross-section plane.
    section : (n, k, 2) or (k, 2) cross-section coordinates in (normal, binormal),
        so the section may taper or change shape along the path.

    The swept grid plus two fan caps is closed by construction; its winding is fixed
    from the sign of the enclosed volume, so callers need not care about orientation.
    """
    n = len(centres)
    section = np.broadcast_to(section, (n, *section.shape[-2:]))
    k = section.shape[1]
    rings = centres[:, None, :] + section[..., 0:1] * normals[:, None, :] + section[..., 1:2] * binormals[:, None, :]
    vertices = np.concatenate([rings.reshape(-1, 3), centres[[0, -1]]])
    i = np.arange(n - 1)[:, None]
    j = np.arange(k)[None, :]
    a = i * k + j
    b = i * k + (j + 1) % k
    c = a + k
    d = b + k
    quads = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    start, end = n * k, n * k + 1
    ring = np.arange(k)
    cap0 = np.column_stack([np.full(k, start), (ring + 1) % k, ring])
    cap1 = np.column_stack([np.full(k, end), (n - 1) * k + ring, (n - 1) * k + (ring + 1) % k])
    faces = np.concatenate([quads, cap0, cap1])
    tri = vertices[faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if volume < 0:
        faces = faces[:, ::-1]
    return to_manifold(vertices, faces)


def planar_frames(centres: np.ndarray, plane_normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames along a path that lies in a plane: the binormal is the plane's normal and
    the normal is in-plane, perpendicular to the tangent (no twist, no flips)."""
    tangent = np.gradient(centres, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    binormal = np.broadcast_to(np.asarray(plane_normal, dtype=np.float64), centres.shape).copy()
    normal = np.cross(binormal, tangent)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return normal, binormal
