"""The canonical object frame (spec section 1), computed from a mesh.

Origin at the bounding-box centre, z along the object's up or symmetry axis, x along
the longest horizontal extent (the tightest rectangle around the footprint). Signs are
fixed by one rule: each free axis points to where the bounding box reaches further
past the surface centroid, which turns a mug's x towards its handle. A bent object
(``arc``, the banana) instead turns the convex side of its bend to +y: the bend is its
one strong asymmetry.

The built-in library stores these transforms (``tools/build_ycb_library.py``); user
libraries compute them when loaded, with this same code.
"""

from __future__ import annotations

import numpy as np
import trimesh

from clutter_shape.geometry.transforms import rotation_z
from clutter_shape.objects.categories import UpRule, XRule


def _area_weighted_centroid_and_cov(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    centers = mesh.triangles_center
    weights = mesh.area_faces / mesh.area_faces.sum()
    mean = weights @ centers
    diff = centers - mean
    cov = (diff * weights[:, None]).T @ diff
    return mean, cov


def _rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose third row is ``axis``: applied to points it maps ``axis`` to +z."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


BEND_MIN = 1e-3
"""A footprint whose ends lie less than this (m) off its middle's line is straight: the
``arc`` rule then falls back to the reach rule."""


def _bend(mesh: trimesh.Trimesh, rot: np.ndarray) -> float:
    """How far (m) the ends of the footprint lie towards +y from its middle, in the frame
    ``rot``; 0 for a straight one. An area-weighted fit y = a x^2 + b x + c of the face
    centres gives a (L/2)^2, with L the footprint's length along x."""
    centres = mesh.triangles_center @ rot.T
    x, y = centres[:, 0] - centres[:, 0].mean(), centres[:, 1]
    weights = np.sqrt(mesh.area_faces)
    design = np.stack([x**2, x, np.ones_like(x)], axis=1) * weights[:, None]
    a = np.linalg.lstsq(design, y * weights, rcond=None)[0][0]
    bend = float(a * (0.5 * np.ptp(x)) ** 2)
    return bend if abs(bend) >= BEND_MIN else 0.0


def canonical_transform(mesh: trimesh.Trimesh, up: UpRule = "mesh_z", x_axis: XRule = "footprint") -> np.ndarray:
    """The transform T_canon_from_mesh (4, 4) float64 that puts ``mesh`` in its canonical frame.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The model in metres, in its own frame.
    up : {"mesh_z", "longest"}
        ``mesh_z`` keeps the mesh's z as up; ``longest`` takes the principal axis of
        largest area-weighted spread (for objects whose symmetry axis lies flat).
    x_axis : {"footprint", "handle", "arc"}
        ``footprint``: long side of the tightest footprint rectangle; ``handle``: towards
        the footprint point farthest from the vertical axis through the centroid; ``arc``:
        the footprint's long side, the convex side of the bend towards +y.
    """
    centroid, cov = _area_weighted_centroid_and_cov(mesh)
    if up == "mesh_z":
        rot = np.eye(3)
    elif up == "longest":
        _, vecs = np.linalg.eigh(cov)
        rot = _rotation_z_to(vecs[:, -1])
    else:
        raise ValueError(f"unknown up rule {up!r}")

    pts = mesh.vertices @ rot.T
    if x_axis == "handle":
        offsets = pts[:, :2] - (rot @ centroid)[:2]
        far = offsets[np.argmax(np.einsum("ij,ij->i", offsets, offsets))]
        angle = -np.arctan2(far[1], far[0])
    elif x_axis in ("footprint", "arc"):
        # Tightest rectangle around the footprint; its long side becomes x.
        to_rect, rect_extent = trimesh.bounds.oriented_bounds_2D(pts[:, :2])
        angle = np.arctan2(to_rect[1, 0], to_rect[0, 0])
        if rect_extent[1] > rect_extent[0]:
            angle += np.pi / 2
    else:
        raise ValueError(f"unknown x rule {x_axis!r}")
    rot = rotation_z(angle) @ rot

    pts = mesh.vertices @ rot.T
    box_centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    reach = box_centre - rot @ centroid
    bend = _bend(mesh, rot) if x_axis == "arc" else 0.0
    turn = bend > 0 if bend else x_axis != "handle" and reach[0] < 0
    if turn:  # 180 degrees about z
        rot = np.diag([-1.0, -1.0, 1.0]) @ rot
    if up == "longest" and reach[2] < 0:  # turn 180 degrees about x
        rot = np.diag([1.0, -1.0, -1.0]) @ rot

    pts = mesh.vertices @ rot.T
    box_centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    transform = np.eye(4)
    transform[:3, :3] = rot
    transform[:3, 3] = -box_centre
    return transform
