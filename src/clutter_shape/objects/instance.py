"""One object instance: a library model with a box-cage deformation applied."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh
from PIL import Image

from clutter_shape.objects.deformation import Deformation, deform_points, deform_vertices
from clutter_shape.objects.library import ObjectLibrary, ObjectModel


@dataclass(frozen=True, eq=False)
class InstanceGeometry:
    """The complete shape of an instance in its own canonical frame (metres)."""

    vertices: np.ndarray
    """(n, 3) float64 deformed vertices, bounding box centred on the origin."""
    faces: np.ndarray
    """(m, 3) int64 triangles (the model's)."""
    pieces: list[np.ndarray]
    """Convex collision pieces, each (k, 3) float64, deformed like the mesh."""
    index_list: list[int] | None = None
    """``faces`` as a flat list, shared by all instances of a model."""
    uv: np.ndarray | None = None
    texture: Image.Image | None = None

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def extent(self) -> np.ndarray:
        """(3,) float64 bounding-box size in the canonical frame."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        return np.asarray(self.mesh.vertex_normals, dtype=np.float64)

    @cached_property
    def bullet_arrays(self) -> dict[str, list]:
        """Vertices, indices, normals (and uvs) as the lists PyBullet's createVisualShape
        takes, built once for both the scene and the silhouette clients.

        PyBullet 3.2 keeps a reference to every sequence passed to createVisualShape, so
        these lists are never freed (about 2.5 MB per instance). Sharing them between
        clients and the index list between instances keeps that small; long runs go
        through worker processes that are replaced regularly (``sim.generate``)."""
        arrays = {
            "vertices": self.vertices.tolist(),
            "indices": self.index_list if self.index_list is not None else self.faces.reshape(-1).tolist(),
            "normals": self.vertex_normals.tolist(),
        }
        if self.uv is not None:
            arrays["uvs"] = self.uv.tolist()
        return arrays

    def sample_surface(self, count: int, seed: int) -> np.ndarray:
        """(count, 3) float32 points uniform over the surface area, reproducible for ``seed``."""
        points, _ = trimesh.sample.sample_surface(self.mesh, count, seed=seed)
        return np.asarray(points, dtype=np.float32)


def instance_geometry(library: ObjectLibrary, model: ObjectModel, deformation: Deformation) -> InstanceGeometry:
    """Deform ``model``'s canonical mesh and its collision pieces by ``deformation``."""
    base = library.mesh(model)
    vertices, offset = deform_vertices(base.vertices, deformation)
    z_bounds = (float(base.vertices[:, 2].min()), float(base.vertices[:, 2].max()))
    pieces = [deform_points(p, deformation, z_bounds) - offset for p in library.collision_pieces(model)]
    return InstanceGeometry(
        vertices=vertices,
        faces=base.faces,
        pieces=pieces,
        index_list=base.index_list,
        uv=base.uv,
        texture=base.texture,
    )
