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
from functools import cached_property

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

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

    observed : (n, 3) world points of the segment (``config.max_points`` of them drawn when
    there are more); base, normals : (s, 3) samples of the template deformed by its eps alone
    (alpha 1) and their normals, canonical frame; pose : (4, 4) start; alpha : (3,) start (and
    the prior's centre); ``tied`` keeps alpha_x = alpha_y; without ``scale_free`` alpha stays;
    ``table`` adds the table's pairs. One row of ``refine_poses_and_scales``.
    """
    observed = point_subset(observed, config)
    poses, alphas = refine_poses_and_scales(
        [IcpProblem(observed, base, normals)],
        pose[None],
        np.asarray(alpha)[None],
        config,
        scale_range,
        np.array([tied]),
        scale_free,
        table,
    )
    return poses[0], alphas[0]


def point_subset(observed: np.ndarray, config: IcpConfig) -> np.ndarray:
    """At most ``config.max_points`` of the points (n, 3), float64: a fixed draw by ``config.seed``."""
    observed = np.asarray(observed, dtype=np.float64)
    if len(observed) > config.max_points:
        pick = np.random.default_rng(config.seed).choice(len(observed), config.max_points, replace=False)
        observed = observed[pick]
    return observed


@dataclass(frozen=True, eq=False)
class IcpProblem:
    """What one row of the batched refinement fits: observed world points (n, 3) and template
    samples with normals (s, 3) each. Rows may share one problem (the re-ranking's candidates
    of one segment), and then share its k-d tree."""

    observed: np.ndarray
    base: np.ndarray
    normals: np.ndarray

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.base)


def _tie_matrix(tied: np.ndarray) -> np.ndarray:
    """(C, 3, 3) P with alpha = P theta: theta's x stands for both alpha_x and alpha_y where
    ``tied`` (its middle entry then unused, held at its start by the prior alone)."""
    matrix = np.broadcast_to(np.eye(3), (len(tied), 3, 3)).copy()
    matrix[tied] = [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    return matrix


def refine_poses_and_scales(
    problems: list[IcpProblem],
    poses: np.ndarray,
    alphas: np.ndarray,
    config: IcpConfig,
    scale_range: tuple[float, float],
    tied: np.ndarray,
    scale_free: bool = True,
    table: TableConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Refined T_world_obj (C, 4, 4) and alpha (C, 3) of C rows, each ``problems[c]`` from the
    start ``poses[c]``, ``alphas[c]`` (``tied[c]``: alpha_x = alpha_y), in one batch: the
    re-ranking's candidates of a segment, or a scene's winners. Every row follows exactly the
    steps of ``refine_pose_and_scale`` (a row whose pairs fall below 6 in weight stops where
    it is); the rows are padded to a common count of points with weight 0."""
    count = len(problems)
    rotation = np.array(poses[:, :3, :3], dtype=np.float64)
    translation = np.array(poses[:, :3, 3], dtype=np.float64)
    alpha0 = np.asarray(alphas, dtype=np.float64)
    alpha = alpha0.copy()
    if count == 0 or config.iterations == 0:
        return np.array(poses, dtype=np.float64), alpha
    n = max(len(p.observed) for p in problems)
    observed = np.zeros((count, n, 3))
    present = np.zeros((count, n), dtype=bool)
    for c, problem in enumerate(problems):
        observed[c, : len(problem.observed)] = problem.observed
        present[c, : len(problem.observed)] = True
    base = np.stack([p.base for p in problems])
    normals = np.stack([p.normals for p in problems])
    shared: dict[int, list[int]] = {}
    for c, problem in enumerate(problems):
        shared.setdefault(id(problem), []).append(c)
    tied_rows = np.asarray(tied, dtype=bool)
    tie = _tie_matrix(tied_rows)
    theta0 = alpha0.copy()
    theta0[tied_rows, 1] = 0.0
    low, high = scale_range
    active = np.ones(count, dtype=bool)
    rows = np.arange(count)[:, None]
    for _ in range(config.iterations):
        q = (observed - translation[:, None]) @ rotation  # R^T (p - t)
        nearest = np.zeros((count, n), dtype=np.int64)
        for members in shared.values():
            tree = problems[members[0]].tree
            pairs = tree.query((q[members] / alpha[members, None]).reshape(-1, 3))[1]
            nearest[members] = pairs.reshape(len(members), n)
        b = base[rows, nearest]
        nrm = stretched_normals(normals[rows, nearest], alpha[:, None])
        gap_vector = q - b * alpha[:, None]
        residual = (gap_vector * nrm).sum(axis=2)
        gap = np.sqrt(np.square(gap_vector).sum(axis=2))
        weight = np.where(
            present & (gap <= config.max_distance), 1.0 / (1.0 + (residual / config.robust) ** 2) ** 2, 0.0
        )
        active &= weight.sum(axis=1) >= 6
        if not active.any():
            break
        # Pose: q' = exp(-[w]) q - v, residual r - w . (q x n) - v . n.
        qt, bt, nt, wt = with_table(q, b, nrm, weight, base, alpha, rotation, translation, table)
        residual = ((qt - bt * alpha[:, None]) * nt).sum(axis=2)
        jacobian = np.concatenate([_cross(qt, nt), nt], axis=2)
        weighted = (jacobian * wt[..., None]).transpose(0, 2, 1)
        lhs = weighted @ jacobian + config.damping * np.eye(6)
        lhs[~active] = np.eye(6)  # rows that stopped: any solvable system, its step unused
        step = np.linalg.solve(lhs, weighted @ residual[..., None])[..., 0]
        turned = rotation @ Rotation.from_rotvec(step[:, :3]).as_matrix()
        moved = translation + np.einsum("cij,cj->ci", turned, step[:, 3:])
        rotation[active], translation[active] = turned[active], moved[active]
        if not scale_free:
            continue
        # Scale: residual n . q - sum_j n_j b_j alpha_j, pose held.
        q = (observed - translation[:, None]) @ rotation
        qt, bt, nt, wt = with_table(q, b, nrm, weight, base, alpha, rotation, translation, table)
        design = (nt * bt) @ tie  # d residual / d theta_k = -(n * b) P
        target = (nt * qt).sum(axis=2)
        prior = config.scale_prior * weight.sum(axis=1)[:, None, None] * np.eye(3)
        weighted = (design * wt[..., None]).transpose(0, 2, 1)
        lhs = weighted @ design + prior
        lhs[tied_rows] += np.diag([0.0, 1.0, 0.0])  # theta_y unused where tied: held at 0
        lhs[~active] = np.eye(3)
        rhs = (weighted @ target[..., None])[..., 0] + (prior @ theta0[..., None])[..., 0]
        solved = np.clip(np.linalg.solve(lhs, rhs[..., None])[..., 0], low, high)
        alpha[active] = np.einsum("cij,cj->ci", tie, solved)[active]
    u, _, vt = np.linalg.svd(rotation)  # back onto SO(3) exactly
    out = np.broadcast_to(np.eye(4), (count, 4, 4)).copy()
    out[:, :3, :3], out[:, :3, 3] = u @ vt, translation
    return out, alpha


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of (..., 3) arrays, written out (``np.cross`` costs several times more here)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def stretched_normals(normals: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Template normals (..., m, 3) carried onto the template stretched by alpha (..., 1, 3)
    or (3,), unit length."""
    n = normals / alpha
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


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
    """The ICP's pairs of C rows (points q, unstretched partners b, normals n (C, n, 3) and
    weights (C, n); canonical frame) with the table's appended: each template sample of
    ``base`` (C, s, 3) that the pose sinks below the table, paired with its foot on the table
    plane (``pose.support.table_pairs``) at ``table.icp_weight``; rows with fewer sunken
    samples than the most are padded with weight 0."""
    if table is None or table.icp_weight == 0:
        return q, b, n, weight
    sunk, height, up = table_pairs(base * alpha[:, None], rotation, translation, table.margin)
    most = int(sunk.sum(axis=1).max())
    if most == 0:
        return q, b, n, weight
    order = np.argsort(~sunk, axis=1, kind="stable")[:, :most]  # the sunken samples first
    rows = np.arange(len(q))[:, None]
    kept, chosen = sunk[rows, order], base[rows, order]
    feet = chosen * alpha[:, None] - height[rows, order, None] * up[:, None]
    return (
        np.concatenate([q, feet], axis=1),
        np.concatenate([b, chosen], axis=1),
        np.concatenate([n, np.broadcast_to(up[:, None], (len(q), most, 3))], axis=1),
        np.concatenate([weight, np.where(kept, table.icp_weight, 0.0)], axis=1),
    )
