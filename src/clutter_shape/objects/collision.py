"""Collision shapes: a convex hull, or a cached convex decomposition for concave models.

PyBullet treats every dynamic mesh as convex. A mug or a bowl needs several convex
pieces (V-HACD, built into PyBullet) or its opening behaves like a solid lid. The
decomposition takes seconds, so it is cached on disk under a key made from the mesh's
content and the V-HACD settings: the cache never serves a stale shape.

Pieces are computed once on the undeformed canonical mesh; a deformed instance applies
the same box-cage deformation to the pieces' vertices.
"""

from __future__ import annotations

import hashlib
import tempfile
import zipfile
from dataclasses import asdict, dataclass
from importlib.metadata import version
from pathlib import Path

import numpy as np
import trimesh

from clutter_shape.atomic_io import atomic_write
from clutter_shape.cache import cache_dir
from clutter_shape.native_output import silence_native_output


@dataclass(frozen=True)
class DecompositionConfig:
    """V-HACD settings (see PyBullet's ``vhacd``)."""

    resolution: int = 100_000
    """Voxels used to approximate the volume: finer follows thin walls better."""
    max_vertices_per_hull: int = 64
    concavity: float = 0.01
    """Allowed concavity per piece: 0.01 keeps a bowl near 30 pieces (0.0025 gives 60 and
    doubles the cost of every simulation step) while its inside stays open."""


def mesh_key(vertices: np.ndarray, faces: np.ndarray, config: DecompositionConfig) -> str:
    """A content hash of a mesh, the decomposition settings and the PyBullet release that
    runs V-HACD (a new release may decompose differently)."""
    digest = hashlib.sha256()
    digest.update(f"pybullet-{version('pybullet')}".encode())
    digest.update(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
    digest.update(np.ascontiguousarray(faces, dtype="<i8").tobytes())
    digest.update(repr(sorted(asdict(config).items())).encode())
    return digest.hexdigest()


def _read_obj_pieces(path: Path) -> list[np.ndarray]:
    """Vertices of each ``o`` group of a V-HACD output OBJ."""
    pieces: list[list[list[float]]] = []
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            pieces.append([])
        elif line.startswith("v "):
            if not pieces:
                pieces.append([])
            pieces[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(p, dtype=np.float64) for p in pieces if len(p) >= 4]


def _run_vhacd(vertices: np.ndarray, faces: np.ndarray, config: DecompositionConfig) -> list[np.ndarray]:
    from clutter_shape.bullet import pybullet

    with tempfile.TemporaryDirectory(prefix="clutter-shape-vhacd-") as tmp:
        src, dst, log = Path(tmp, "in.obj"), Path(tmp, "out.obj"), Path(tmp, "log.txt")
        trimesh.Trimesh(vertices, faces, process=False).export(src)
        with silence_native_output():
            pybullet.vhacd(
                str(src),
                str(dst),
                str(log),
                resolution=config.resolution,
                maxNumVerticesPerCH=config.max_vertices_per_hull,
                concavity=config.concavity,
            )
        pieces = _read_obj_pieces(dst) if dst.is_file() else []
    if not pieces:
        raise RuntimeError("V-HACD produced no convex pieces")
    return pieces


def convex_decomposition(
    vertices: np.ndarray, faces: np.ndarray, config: DecompositionConfig | None = None
) -> list[np.ndarray]:
    """Convex pieces of a mesh, each a (k, 3) float64 vertex array in the mesh's frame.

    Cached in ``$CLUTTER_SHAPE_CACHE/collision`` (default ``~/.cache/clutter-shape``);
    parallel workers may race to fill an entry, and the atomic rename makes that safe.
    """
    config = config or DecompositionConfig()
    path = cache_dir("collision") / f"{mesh_key(vertices, faces, config)}.npz"
    if path.is_file():
        try:
            with np.load(path) as data:
                return [data[k] for k in sorted(data.files)]
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            path.unlink(missing_ok=True)  # a corrupt entry is rebuilt
    pieces = _run_vhacd(vertices, faces, config)
    with atomic_write(path) as handle:
        np.savez(handle, **{f"piece_{i:03d}": p for i, p in enumerate(pieces)})
    return pieces


def collision_pieces(vertices: np.ndarray, faces: np.ndarray, concave: bool) -> list[np.ndarray]:
    """The convex pieces PyBullet should use: the hull for convex models, else V-HACD."""
    if concave:
        return convex_decomposition(vertices, faces)
    hull = trimesh.Trimesh(vertices, faces, process=False).convex_hull
    return [np.asarray(hull.vertices, dtype=np.float64)]
