"""Exact 3D intersection-over-union of two oriented bounding boxes.

Why exact: the common NOCS-style evaluation approximates the IoU of oriented boxes by the IoU of the axis-aligned
bounding boxes of their corners. For rotated boxes that inflates both the box volumes and their overlap, so the
score is wrong in either direction: two equal thin rods crossing at 90 degrees, each turned 45 degrees about z, have
identical axis-aligned bounding boxes and score 1.0 (an over-count; the true IoU is tiny), while a cube against the
same cube turned 45 degrees about z scores 0.5 although the true IoU is about 0.707. Rotation errors are thus
mis-scored. Here the intersection of the two boxes is computed as the convex polyhedron it really is.

Method: the intersection of two convex polyhedra is a convex polyhedron whose vertices are
  (1) vertices of box A that lie inside box B,
  (2) vertices of box B that lie inside box A,
  (3) points where an edge of A crosses a face of B, and where an edge of B crosses a face of A.
Every one of these candidate points is computed in closed form (in the frame of the box whose faces are
involved, where that box is axis-aligned and centred, so a face is just ``x_k = +-h_k``). The volume is then the
volume of the convex hull of the candidates (scipy.spatial.ConvexHull). A flat or empty candidate set (no
overlap, boxes touching along a face, edge or corner) has zero volume and yields 0.0 rather than an exception.

Conventions: ``pose`` is a 4x4 rigid transform mapping box-frame coordinates to world coordinates (its translation
is the box centre, its rotation columns are the box axes) and ``extent`` holds the full side lengths along the box's
x, y and z axes.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

__all__ = ["box_corners", "box_intersection_volume", "box_iou", "symmetric_box_iou"]

# Sign pattern of the 8 corners of a centred box: corner i has bit k of i set <=> coordinate k is positive.
_CORNER_SIGNS = np.array([[1.0 if (i >> k) & 1 else -1.0 for k in range(3)] for i in range(8)])
# The 12 edges join corners whose indices differ in exactly one bit.
_EDGES = np.array([(i, i | (1 << k)) for i in range(8) for k in range(3) if not (i >> k) & 1])

# Relative tolerance (times the box size) for "point lies inside a box" tests; candidates on a face must pass.
_REL_TOL = 1e-9


def _check_box(pose: np.ndarray, extent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pose = np.asarray(pose, dtype=float)
    extent = np.asarray(extent, dtype=float)
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 matrix, got shape {pose.shape}")
    if extent.shape != (3,):
        raise ValueError(f"extent must have shape (3,), got shape {extent.shape}")
    if np.any(extent < 0) or not np.all(np.isfinite(extent)):
        raise ValueError(f"extent must be finite and non-negative, got {extent}")
    return pose, extent


def box_corners(pose: np.ndarray, extent: np.ndarray) -> np.ndarray:
    """Return the (8, 3) world coordinates of the corners of an oriented box.

    Corner ``i`` has box-frame coordinates ``s * extent / 2`` where ``s[k] = +1`` if bit ``k`` of ``i`` is set and
    ``-1`` otherwise, so corners differing in one index bit share an edge.
    """
    pose, extent = _check_box(pose, extent)
    local = _CORNER_SIGNS * (0.5 * extent)
    return local @ pose[:3, :3].T + pose[:3, 3]


def _transform(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


def _rigid_inverse(transform: np.ndarray) -> np.ndarray:
    # Inverting via the transpose keeps the relative transform exactly rigid (no general matrix inverse).
    inv = np.eye(4)
    rot_t = transform[:3, :3].T
    inv[:3, :3] = rot_t
    inv[:3, 3] = -rot_t @ transform[:3, 3]
    return inv


def _inside(points: np.ndarray, half: np.ndarray, tol: float) -> np.ndarray:
    """Mask of points (in a box's own frame) inside the centred box with half sizes ``half``, faces included."""
    return np.all(np.abs(points) <= half + tol, axis=-1)


def _edge_face_crossings(corners: np.ndarray, half: np.ndarray, tol: float) -> np.ndarray:
    """Points where the 12 edges of a box (corners given in another box's frame) cross that box's 6 face planes.

    Only crossings lying within the face (i.e. inside the other box, up to ``tol``) are returned, shape (m, 3).
    Edges parallel to a plane are skipped: their contribution is already covered by edge endpoints and by
    crossings of the adjacent edges.
    """
    start = corners[_EDGES[:, 0]]  # (12, 3)
    direction = corners[_EDGES[:, 1]] - start  # (12, 3)
    planes = np.stack([-half, half], axis=-1)  # (3, 2): plane x_k = planes[k, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (planes[None, :, :] - start[:, :, None]) / direction[:, :, None]  # (12, 3, 2)
    valid = np.isfinite(t) & (t >= 0.0) & (t <= 1.0)
    edge_idx, _, _ = np.nonzero(valid)
    if edge_idx.size == 0:
        return np.empty((0, 3))
    points = start[edge_idx] + t[valid][:, None] * direction[edge_idx]
    return points[_inside(points, half, tol)]


def box_intersection_volume(
    pose_a: np.ndarray, extent_a: np.ndarray, pose_b: np.ndarray, extent_b: np.ndarray
) -> float:
    """Exact volume of the intersection of two oriented boxes.

    The intersection is a convex polyhedron; its vertices are gathered in closed form (box vertices inside the
    other box plus edge/face crossings in both directions) in box B's frame and its volume is that of their
    convex hull. Returns 0.0 for disjoint boxes and for zero-volume contacts (shared face, edge or corner) and for
    degenerate boxes with a zero extent; never raises on such configurations.
    """
    pose_a, extent_a = _check_box(pose_a, extent_a)
    pose_b, extent_b = _check_box(pose_b, extent_b)
    half_a = 0.5 * extent_a
    half_b = 0.5 * extent_b
    if np.any(half_a == 0.0) or np.any(half_b == 0.0):
        return 0.0

    # Cheap rejection: boxes whose bounding spheres are apart cannot overlap.
    if np.linalg.norm(pose_a[:3, 3] - pose_b[:3, 3]) > np.linalg.norm(half_a) + np.linalg.norm(half_b):
        return 0.0

    a_to_b = _rigid_inverse(pose_b) @ pose_a  # box-A frame -> box-B frame
    b_to_a = _rigid_inverse(a_to_b)
    tol = _REL_TOL * float(max(half_a.max(), half_b.max()))

    corners_a_in_b = _transform(_CORNER_SIGNS * half_a, a_to_b)
    corners_b_in_a = _transform(_CORNER_SIGNS * half_b, b_to_a)
    corners_b = _CORNER_SIGNS * half_b

    candidates = np.concatenate(
        [
            corners_a_in_b[_inside(corners_a_in_b, half_b, tol)],
            corners_b[_inside(corners_b_in_a, half_a, tol)],
            _edge_face_crossings(corners_a_in_b, half_b, tol),
            _transform(_edge_face_crossings(corners_b_in_a, half_a, tol), a_to_b),
        ]
    )
    if len(candidates) < 4:
        return 0.0
    # Fast flatness check: a set whose spread has a (near) zero singular value is planar -> zero volume.
    centred = candidates - candidates.mean(axis=0)
    if np.linalg.svd(centred, compute_uv=False)[-1] <= tol:
        return 0.0
    try:
        volume = ConvexHull(centred).volume
    except QhullError:
        return 0.0
    # Clamp to the smaller box: rounding must never push the intersection above either volume.
    return float(min(volume, np.prod(extent_a), np.prod(extent_b)))


def box_iou(pose_a: np.ndarray, extent_a: np.ndarray, pose_b: np.ndarray, extent_b: np.ndarray) -> float:
    """Exact 3D IoU of two oriented boxes: ``inter / (vol_a + vol_b - inter)``, in ``[0, 1]``.

    Two zero-volume boxes have an undefined IoU; 0.0 is returned in that case.
    """
    inter = box_intersection_volume(pose_a, extent_a, pose_b, extent_b)
    union = float(np.prod(extent_a)) + float(np.prod(extent_b)) - inter
    if union <= 0.0:
        return 0.0
    return float(min(max(inter / union, 0.0), 1.0))


def _rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    rot = np.eye(4)
    rot[:2, :2] = [[c, -s], [s, c]]
    return rot


def symmetric_box_iou(
    pose_pred: np.ndarray,
    extent_pred: np.ndarray,
    pose_gt: np.ndarray,
    extent_gt: np.ndarray,
    steps: int = 36,
) -> float:
    """Best IoU over turns of the predicted box about its own z axis, for objects symmetric about z.

    For a rotationally symmetric object (bottle, can, bowl) the yaw of a predicted pose about the symmetry axis
    is arbitrary, so the IoU should not penalise it. The predicted box is turned about its own z axis through its
    centre (``pose_pred @ Rz(theta)``) by ``theta = k * pi / steps`` for ``k = 0 .. steps - 1`` and the maximum
    IoU is returned.

    Why only ``[0, pi)``: a box is mapped onto itself by a 180-degree turn about any of its axes, so
    ``theta`` and ``theta + pi`` give the same box and the range ``[pi, 2 pi)`` would only repeat the work.
    The default ``steps=36`` samples every 5 degrees; the result is a lower bound of the continuous maximum.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    pose_pred = np.asarray(pose_pred, dtype=float)
    best = 0.0
    for k in range(steps):
        turned = pose_pred @ _rot_z(k * np.pi / steps)
        best = max(best, box_iou(turned, extent_pred, pose_gt, extent_gt))
        if best >= 1.0:
            break
    return best
