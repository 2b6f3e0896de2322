"""In-memory form of one simulated scene, as the writer stores it (spec section 1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clutter_shape.geometry.camera import Camera
from clutter_shape.objects.deformation import Deformation


@dataclass(frozen=True, eq=False)
class InstanceRecord:
    """Ground truth of one instance that stayed in the workspace."""

    obj_id: int
    category: str
    source_model: str
    T_world_obj: np.ndarray
    """(4, 4) pose of the canonical frame in the world, metres."""
    extent: np.ndarray
    """(3,) canonical bounding-box size after deformation, metres."""
    deformation: Deformation
    colour: tuple[float, float, float]
    held_out: bool
    """True when the deformation came from the held-out range."""
    gt_points: np.ndarray
    """(P, 3) float32 points uniform on the complete deformed surface, canonical frame."""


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
    instances: list[InstanceRecord]
    views: list[ViewRecord]
    removed: list[dict] = field(default_factory=list)
    """Objects that left the workspace, with what they were and where they went."""
    settle: dict = field(default_factory=dict)
    """How the pile came to rest: steps and whether every object was at rest."""
