"""In-memory form of a simulated scene (spec section 1): what the writer stores and,
for the instances, what the reader gives back."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clutter_shape.geometry.camera import Camera
from clutter_shape.objects.deformation import Deformation
from clutter_shape.objects.symmetry import SymmetryGroup, instance_group


@dataclass(frozen=True, eq=False)
class InstanceGT:
    """Ground truth of one instance: an entry of ``scene_objects.json``."""

    inst_id: int
    """Index of the instance in scene_gt order (and in mask_visib file names)."""
    obj_id: int
    category: str
    source_model: str
    T_world_obj: np.ndarray
    """(4, 4) pose of the canonical frame in the world, metres."""
    extent: np.ndarray
    """(3,) canonical bounding-box size after deformation, metres."""
    deformation: Deformation
    colour: tuple[float, float, float]
    held_out_deformation: bool
    """True when the deformation came from the held-out range."""
    handle_visible: bool | None = None
    """Mugs (frames version 2): whether the fused observed cloud shows the handle (spec
    section 1's rule); None for other categories and for version-1 datasets."""

    @property
    def group(self) -> SymmetryGroup:
        """The instance's symmetry group (a box's alike sides, a mug's hidden handle)."""
        return instance_group(self.category, self.extent, self.handle_visible)

    def to_json(self) -> dict:
        return {
            "inst_id": self.inst_id,
            "obj_id": self.obj_id,
            "category": self.category,
            "source_model": self.source_model,
            "T_world_obj": np.asarray(self.T_world_obj, dtype=np.float64).tolist(),
            "extent": [float(e) for e in self.extent],
            "deformation": self.deformation.to_json(),
            "color": [float(c) for c in self.colour],
            "held_out_deformation": self.held_out_deformation,
            **({} if self.handle_visible is None else {"handle_visible": self.handle_visible}),
        }

    @classmethod
    def from_json(cls, data: dict) -> InstanceGT:
        """Parse an entry; raises KeyError, TypeError or ValueError on malformed input."""
        return cls(
            inst_id=int(data["inst_id"]),
            obj_id=int(data["obj_id"]),
            category=str(data["category"]),
            source_model=str(data["source_model"]),
            T_world_obj=np.asarray(data["T_world_obj"], dtype=np.float64).reshape(4, 4),
            extent=np.asarray(data["extent"], dtype=np.float64).reshape(3),
            deformation=Deformation.from_json(data["deformation"]),
            colour=tuple(float(c) for c in data.get("color", (0.5, 0.5, 0.5))),  # type: ignore[arg-type]
            held_out_deformation=bool(data.get("held_out_deformation", False)),
            handle_visible=None if data.get("handle_visible") is None else bool(data["handle_visible"]),
        )


@dataclass(frozen=True, eq=False)
class ViewRecord:
    """Images and per-instance annotations of one camera."""

    camera: Camera
    rgb: np.ndarray
    """(h, w, 3) uint8."""
    depth: np.ndarray
    """(h, w) float64 metres, 0 = no measurement."""
    masks_visib: list[np.ndarray]
    """One (h, w) bool visible mask per instance, in instance order."""
    gt_info: list[dict]
    """BOP scene_gt_info entries per instance (bbox_obj, bbox_visib, px_count_*, visib_fract)."""


@dataclass(frozen=True, eq=False)
class SceneRecord:
    seed: int
    instances: list[InstanceGT]
    gt_points: list[np.ndarray]
    """Per instance, (P, 3) float32 points uniform on its complete surface, canonical frame."""
    views: list[ViewRecord]
    removed: list[dict] = field(default_factory=list)
    """Objects that left the workspace, with what they were and where they went."""
    settle: dict = field(default_factory=dict)
    """How the pile came to rest: steps and whether every object was at rest."""
