"""Prediction files (spec section 2): ``objects.json``, ``shapes/`` and ``meshes/`` of one scene.

Writing is ordered so a killed run never looks finished: the old ``objects.json`` goes
first, then shapes, meshes and the segmentation, and ``objects.json`` comes last. Beyond
the spec, ``objects.json`` lists the ``skipped`` instances (too few points, no pose) with
their index in the segmentation the estimator was given.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from clutter_shape.atomic_io import atomic_write
from clutter_shape.dataset.files import load_json, save_json_atomic
from clutter_shape.dataset.predictions import Segmentation, save_segmentation
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import category_id

OBJECTS = "objects.json"
SHAPES_DIR = "shapes"
MESHES_DIR = "meshes"
FORMAT = "clutter-shape-pred/1"


@dataclass(frozen=True, eq=False)
class EstimatedObject:
    """One estimated instance, in the world frame."""

    id: int
    """Index of the instance in the scene's segmentation.npz."""
    category: str
    score: float
    num_points: int
    T_world_obj: np.ndarray
    """(4, 4) pose of the canonical frame, metres."""
    extent: np.ndarray
    """(3,) canonical bounding-box size of the estimated shape, metres."""
    scale: tuple[float, float, float]
    surface: float
    shape_points: np.ndarray = field(repr=False)
    """(P, 3) float32 points on the estimated complete surface, world frame."""
    mesh_vertices: np.ndarray | None = field(default=None, repr=False)
    """(V, 3) world-frame vertices of the deformed template (None when read back without it)."""
    mesh_faces: np.ndarray | None = field(default=None, repr=False)
    template: str = ""
    """Key of the template the deformation applies to (``bottle``, ``bottle.sprayer``); ours,
    beyond the spec, written only when set."""

    @classmethod
    def placed(
        cls,
        id: int,
        segment,
        pose: np.ndarray,
        vertices: np.ndarray,
        faces: np.ndarray,
        samples: np.ndarray,
        scale: np.ndarray,
        surface: float,
        template: str,
    ) -> EstimatedObject:
        """The object of a segment (its category, score and points) whose canonical-frame
        ``vertices`` (V, 3) and surface ``samples`` (P, 3) stand at ``pose`` (4, 4)."""
        from clutter_shape.geometry.transforms import transform_points

        return cls(
            id=id,
            category=segment.category,
            score=segment.score,
            num_points=len(segment.points),
            T_world_obj=pose,
            extent=vertices.max(axis=0) - vertices.min(axis=0),
            scale=tuple(float(v) for v in scale),  # type: ignore[arg-type]
            surface=float(surface),
            shape_points=transform_points(pose, samples).astype(np.float32),
            mesh_vertices=transform_points(pose, vertices),
            mesh_faces=faces,
            template=template,
        )

    @property
    def mesh(self) -> trimesh.Trimesh | None:
        """The deformed template as a mesh, world frame (None when read back without it)."""
        if self.mesh_vertices is None or self.mesh_faces is None:
            return None
        return trimesh.Trimesh(self.mesh_vertices, self.mesh_faces, process=False)

    def to_json(self) -> dict:
        deformation: dict = {"scale": [float(s) for s in self.scale], "surface": float(self.surface)}
        if self.template:
            deformation["template"] = self.template
        return {
            "id": self.id,
            "category": self.category,
            "score": float(self.score),
            "num_points": int(self.num_points),
            "T_world_obj": np.asarray(self.T_world_obj, dtype=np.float64).tolist(),
            "extent": [float(e) for e in self.extent],
            "deformation": deformation,
            "shape": f"{SHAPES_DIR}/{self.id}.ply",
            "mesh": f"{MESHES_DIR}/{self.id}.ply",
        }


def save_estimates(
    pred_dir: Path,
    scene: str,
    method: dict,
    objects: list[EstimatedObject],
    skipped: list[dict],
    segmentation: Segmentation,
) -> Path:
    """Write one scene's estimates; ``segmentation`` must index ``objects`` in order."""
    if len(segmentation.instance_category) != len(objects) or any(o.id != i for i, o in enumerate(objects)):
        raise ValueError("objects must be numbered 0..M-1 as the segmentation's instances")
    pred_dir.mkdir(parents=True, exist_ok=True)
    (pred_dir / OBJECTS).unlink(missing_ok=True)
    for name in (SHAPES_DIR, MESHES_DIR):
        shutil.rmtree(pred_dir / name, ignore_errors=True)
        (pred_dir / name).mkdir()
    for obj in objects:
        with atomic_write(pred_dir / SHAPES_DIR / f"{obj.id}.ply") as handle:
            handle.write(trimesh.PointCloud(obj.shape_points).export(file_type="ply"))
        mesh = obj.mesh
        if mesh is None:
            raise ValueError(f"object {obj.id} has no mesh to write")
        with atomic_write(pred_dir / MESHES_DIR / f"{obj.id}.ply") as handle:
            handle.write(mesh.export(file_type="ply"))
    save_segmentation(pred_dir, segmentation)
    payload = {
        "format": FORMAT,
        "scene": scene,
        "method": method,
        "objects": [obj.to_json() for obj in objects],
        "skipped": skipped,
    }
    path = pred_dir / OBJECTS
    save_json_atomic(path, payload)
    return path


def _read_points(path: Path) -> np.ndarray:
    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except Exception as exc:  # trimesh raises many kinds for damaged files
        raise ClutterShapeError(f"cannot read {path}: {str(exc).splitlines()[0][:200]}") from None
    points = np.asarray(loaded.vertices, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or not np.all(np.isfinite(points)):
        raise ClutterShapeError(f"{path}: expected a non-empty (n, 3) point set")
    return points


def load_estimates(pred_dir: Path, scene: str | None = None) -> list[EstimatedObject]:
    """Read ``objects.json`` and each object's shape points; raise ClutterShapeError on a bad
    file, or on the prediction of another scene than ``scene`` (its folder name), when given."""
    path = Path(pred_dir) / OBJECTS
    data = load_json(path)
    try:
        if data.get("format") != FORMAT:  # type: ignore[union-attr]
            raise ClutterShapeError(f"{path}: format must be {FORMAT!r}")
        if scene is not None and str(data.get("scene")) != scene:  # type: ignore[union-attr]
            raise ClutterShapeError(
                f"{path} is the prediction of scene {data.get('scene')!r}, not of {scene!r}: "  # type: ignore[union-attr]
                "a prediction folder of another scene?"
            )
        objects = []
        for entry in data["objects"]:  # type: ignore[index]
            try:
                category_id(entry["category"])
            except ClutterShapeError as exc:
                raise ClutterShapeError(f"{path}: object {entry.get('id')}: {exc}") from None
            shape_file = Path(pred_dir) / entry["shape"]
            if not shape_file.is_file():
                raise ClutterShapeError(f"{path}: object {entry['id']} names a missing file {shape_file}")
            deformation = entry.get("deformation", {"scale": [1, 1, 1], "surface": 0})
            objects.append(
                EstimatedObject(
                    id=int(entry["id"]),
                    category=str(entry["category"]),
                    score=float(entry["score"]),
                    num_points=int(entry["num_points"]),
                    T_world_obj=np.asarray(entry["T_world_obj"], dtype=np.float64).reshape(4, 4),
                    extent=np.asarray(entry["extent"], dtype=np.float64).reshape(3),
                    scale=tuple(float(s) for s in deformation["scale"]),  # type: ignore[arg-type]
                    surface=float(deformation["surface"]),
                    shape_points=_read_points(shape_file),
                    template=str(deformation.get("template", "")),
                )
            )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ClutterShapeError(f"{path}: malformed objects.json ({type(exc).__name__}: {exc})") from None
    if [o.id for o in objects] != list(range(len(objects))):
        raise ClutterShapeError(
            f"{path}: object ids must be 0..{len(objects) - 1} in order (they index segmentation.npz)"
        )
    return objects
