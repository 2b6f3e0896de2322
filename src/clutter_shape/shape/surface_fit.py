"""Fit the deformed template's surface to the observed points (beyond the paper).

The box cage and the surface factor move a template with four numbers, so a shape the
category template does not foresee (a spray head on a bottle, a dent, a flat side) stays
wrong where the cameras saw it plainly. Several views see most of an object, so this step
moves each template vertex along its normal towards the observed points it explains, and
lets the unseen vertices follow their neighbours smoothly:

1. Each observed point is assigned to its nearest template vertex (the data-to-model
   direction of ICP: a thin object's far side, which no observed point is nearest to, is
   not pulled onto its near side), if it lies within ``radius``.
2. A vertex's wanted offset is the mean of its points' offsets along its normal.
3. The offsets of all vertices solve one sparse system, ``(W + lambda L + mu I) u = W u_obs``:
   W weighs each vertex by how many points it explains, L is the mesh graph's Laplacian
   (neighbours move together, which also averages the sensor's noise), and mu lets the
   offset fade to zero far from any observation, where the template is all we know.

The mesh keeps the template's faces, so it stays watertight; only its vertices move.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sparse
import trimesh
from scipy.sparse.linalg import cg
from scipy.spatial import cKDTree

from clutter_shape.errors import ClutterShapeError
from clutter_shape.shape.config import SurfaceFitConfig


def mesh_laplacian(faces: np.ndarray, count: int) -> sparse.csr_matrix:
    """Graph Laplacian D - A of the mesh's edges (uniform weights). It depends on the faces
    alone, so ``estimate`` builds it once per template (it costs more than the fit itself)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    ones = np.ones(len(edges))
    adjacency = sparse.coo_matrix((ones, (edges[:, 0], edges[:, 1])), shape=(count, count))
    adjacency = (adjacency + adjacency.T).tocsr()
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return (sparse.diags(degree) - adjacency).tocsr()


def fit_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    observed: np.ndarray,
    config: SurfaceFitConfig,
    laplacian: sparse.csr_matrix | None = None,
) -> np.ndarray:
    """(n, 3) vertices moved along their normals towards ``observed`` (m, 3), same frame.

    ``laplacian``: ``mesh_laplacian(faces, n)``, if the caller keeps one. Returns
    ``vertices`` unchanged (as float64) when no observed point lies within ``config.radius``
    of the template.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
    distance, nearest = cKDTree(vertices).query(observed, distance_upper_bound=config.radius)
    near = np.isfinite(distance)
    if not near.any():
        return vertices
    nearest = nearest[near]
    offsets = np.einsum("ij,ij->i", observed[near] - vertices[nearest], normals[nearest])
    counts = np.bincount(nearest, minlength=len(vertices)).astype(np.float64)
    wanted = np.bincount(nearest, weights=offsets, minlength=len(vertices)) / np.maximum(counts, 1.0)
    weight = np.minimum(counts, config.count_cap) / config.count_cap
    if laplacian is None:
        laplacian = mesh_laplacian(faces, len(vertices))
    # Symmetric positive definite (decay > 0): conjugate gradients, a few times faster than a
    # sparse LU here, to a residual far below a micrometre.
    system = (sparse.diags(weight + config.decay) + config.smoothness * laplacian).tocsr()
    moved, info = cg(system, weight * wanted, rtol=1e-10, atol=0.0, maxiter=10 * len(vertices))
    if info != 0:
        raise ClutterShapeError(f"surface fit: conjugate gradients did not converge ({info} iterations)")
    return vertices + moved[:, None] * normals
