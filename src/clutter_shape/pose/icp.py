"""The final refinement of a pose and its box-cage scale on every observed point: Gauss-Newton
point-to-plane ICP alternating with a linear solve for alpha.

The search (``pose.joint_fit``) fits a few dozen sampled points with a few Adam steps: enough
to rank hypotheses, not to place the winner (it stops about 6 degrees from the truth even
when started 15 degrees away). Here every point of the segment pulls: each is paired with
the nearest sample of the deformed template (the template stretched by alpha, its surface
factor eps held), and

1. the pose moves by the Gauss-Newton step of the robust point-to-plane residuals
   n . (q - s) (q the point in the canonical frame, s its partner, n the partner's normal;
   Geman-McClure-style weights at ``robust`` metres), the classical linearisation of
   Chen and Medioni (1992) / Low (2004);
2. with the pose held, the residuals are linear in alpha (s = alpha * b for the eps-deformed
   template's sample b), so alpha is the least-squares solution with a prior that keeps it
   near the shape stage's regression (what the views do not show stays as regressed), tied
   across x and y for the round categories and clipped to the trained range.

3. with a ``TableConfig``, every template sample that the pose sinks below the table (world
   z = 0) is one more pair, with its foot on the table plane (``pose.support``): the object is
   lifted, or shortened where the views saw only its top.

Pairs are found in the template's unstretched frame (q / alpha against b), so one k-d tree per
instance serves every iteration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from clutter_shape.geometry.transforms import make_transform
from clutter_shape.pose.support import TableConfig, table_pairs


@dataclass(frozen=True)
class IcpConfig:
    """Iterations and weights of the refinement."""

    iterations: int = 10
    """Rounds of pairing, a pose step and a scale step; 0 keeps the start."""
    samples: int = 3000
    """Template surface samples (with their normals) the points are paired with: about 2 mm
    apart on a mug, finer than the 4 mm voxels of the fused cloud."""
    max_points: int = 1500
    """At most this many observed points (a fixed subset when there are more): a 4 mm cloud
    holds fewer for all but the largest boxes and bowls."""
    robust: float = 0.005
    """Metres: residuals beyond this count less (weight 1 / (1 + (r / robust)^2)^2)."""
    max_distance: float = 0.03
    """Pairs further apart than this (m) do not pull at all."""
    scale_prior: float = 1e-4
    """Weight (per point, in m^2 of residual per unit of alpha^2) that holds alpha near its
    start; a point of a 5 cm half-size pays about 1e-3 per unit of alpha along its normal."""
    damping: float = 1e-6
    """Added to the pose step's normal equations, so a flat patch's free slide stays put."""
    seed: int = 0
    """The draw of the point subset and of the template samples."""

    def __post_init__(self) -> None:
        if self.iterations < 0 or self.samples < 10 or self.max_points < 3:
            raise ValueError(f"ICP settings out of range: {self}")
        if not (self.robust > 0 and self.max_distance > 0 and self.scale_prior >= 0):
            raise ValueError(f"ICP settings out of range: {self}")


def template_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(count, 3) points uniform over a canonical-frame mesh and their (count, 3) unit normals."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[face_index], dtype=np.float64)


def refine_pose_and_scale(
    observed: np.ndarray,
    base: np.ndarray,
    normals: np.ndarray,
    pose: np.ndarray,
    alpha: np.ndarray,
    config: IcpConfig,
    scale_range: tuple[float, float],
    tied: bool,
    scale_free: bool = True,
    table: TableConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The refined T_world_obj (4, 4) and alpha (3,) of one instance.

    observed : (n, 3) world points of the segment; base, normals : (s, 3) samples of the
    template deformed by its eps alone (alpha 1) and their normals, canonical frame; pose :
    (4, 4) start; alpha : (3,) start (and the prior's centre); ``tied`` keeps alpha_x =
    alpha_y; without ``scale_free`` alpha stays; ``table`` adds the table's pairs.
    """
    observed = np.asarray(observed, dtype=np.float64)
    if len(observed) > config.max_points:
        pick = np.random.default_rng(config.seed).choice(len(observed), config.max_points, replace=False)
        observed = observed[pick]
    rotation, translation = pose[:3, :3].copy(), pose[:3, 3].copy()
    alpha0 = np.asarray(alpha, dtype=np.float64)
    alpha = alpha0.copy()
    tree = cKDTree(base)
    low, high = scale_range
    for _ in range(config.iterations):
        q = (observed - translation) @ rotation  # R^T (p - t)
        _, nearest = tree.query(q / alpha)
        b = base[nearest]
        n = stretched_normals(normals[nearest], alpha)
        residual = np.einsum("ij,ij->i", q - b * alpha, n)
        gap = np.linalg.norm(q - b * alpha, axis=1)
        weight = np.where(gap <= config.max_distance, 1.0 / (1.0 + (residual / config.robust) ** 2) ** 2, 0.0)
        if weight.sum() < 6:
            break
        # Pose: q' = exp(-[w]) q - v, residual r - w . (q x n) - v . n.
        qt, bt, nt, wt = with_table(q, b, n, weight, base, alpha, rotation, translation, table)
        residual = np.einsum("ij,ij->i", qt - bt * alpha, nt)
        jacobian = np.concatenate([np.cross(qt, nt), nt], axis=1)
        lhs = (jacobian * wt[:, None]).T @ jacobian + config.damping * np.eye(6)
        step = np.linalg.solve(lhs, (jacobian * wt[:, None]).T @ residual)
        rotation = rotation @ Rotation.from_rotvec(step[:3]).as_matrix()
        translation = translation + rotation @ step[3:]
        if not scale_free:
            continue
        # Scale: residual n . q - sum_j n_j b_j alpha_j, pose held.
        q = (observed - translation) @ rotation
        qt, bt, nt, wt = with_table(q, b, n, weight, base, alpha, rotation, translation, table)
        design = nt * bt  # (m, 3): d residual / d alpha_j = -n_j b_j
        target = np.einsum("ij,ij->i", nt, qt)
        if tied:
            design = np.stack([design[:, 0] + design[:, 1], design[:, 2]], axis=1)
            start = alpha0[[0, 2]]
        else:
            start = alpha0
        prior = config.scale_prior * weight.sum() * np.eye(len(start))
        lhs = (design * wt[:, None]).T @ design + prior
        rhs = (design * wt[:, None]).T @ target + prior @ start
        solved = np.clip(np.linalg.solve(lhs, rhs), low, high)
        alpha = np.array([solved[0], solved[0], solved[1]]) if tied else solved
    u, _, vt = np.linalg.svd(rotation)  # back onto SO(3) exactly
    rotation = u @ vt
    return make_transform(rotation, translation), alpha


def stretched_normals(normals: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Template normals (m, 3) carried onto the template stretched by alpha (3,), unit length."""
    n = normals / alpha
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def with_table(
    q: np.ndarray,
    b: np.ndarray,
    n: np.ndarray,
    weight: np.ndarray,
    base: np.ndarray,
    alpha: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    table: TableConfig | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ICP's pairs (points q, unstretched partners b, normals n, weights; canonical frame)
    with the table's appended: each template sample that the pose sinks below the table,
    paired with its foot on the table plane (``pose.support.table_pairs``) at
    ``table.icp_weight``."""
    if table is None or table.icp_weight == 0:
        return q, b, n, weight
    sunk, feet, up = table_pairs(base * alpha, rotation, translation, table.margin)
    count = len(feet)
    if count == 0:
        return q, b, n, weight
    return (
        np.concatenate([q, feet]),
        np.concatenate([b, base[sunk]]),
        np.concatenate([n, np.broadcast_to(up, (count, 3))]),
        np.concatenate([weight, np.full(count, table.icp_weight)]),
    )
