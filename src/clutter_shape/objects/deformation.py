"""Box-cage deformation of a shape: the paper's scale and surface transforms.

    V_d = F_sur(F_sca(V_0))
    F_sca(V) = [a_x V_x, a_y V_y, a_z V_z]
    F_sur(V) = [V_x + eps t V_x, V_y + eps t V_y, V_z],  t = (V_z - V_z_min) / (V_z_max - V_z_min)

Vertices are in the canonical frame (metres): F_sur leaves the bottom face of the cage
as it is and widens (eps > 0) or narrows (eps < 0) the top face by a factor (1 + eps).
The same transform diversifies simulated instances here and is what the shape
estimator regresses later.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from clutter_shape.errors import ClutterShapeError


@dataclass(frozen=True)
class Deformation:
    """Parameters of one box-cage deformation."""

    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """(a_x, a_y, a_z): per-axis scale factors of F_sca."""
    surface: float = 0.0
    """eps of F_sur: relative growth of the top face of the cage."""

    def to_json(self) -> dict:
        return {"scale": [float(s) for s in self.scale], "surface": float(self.surface)}

    @classmethod
    def from_json(cls, data: dict) -> Deformation:
        scale = tuple(float(s) for s in data["scale"])
        if len(scale) != 3:
            raise ClutterShapeError(f"deformation scale needs 3 values, got {len(scale)}")
        return cls(scale=scale, surface=float(data["surface"]))  # type: ignore[arg-type]


def deform_points(points: np.ndarray, deformation: Deformation, z_bounds: tuple[float, float]) -> np.ndarray:
    """Apply F_sur o F_sca to points.

    Parameters
    ----------
    points : (n, 3) float
        Points in the canonical frame of the undeformed shape, metres.
    deformation : Deformation
    z_bounds : (2,) float
        (V_z_min, V_z_max) of the *whole* undeformed shape. Passing the shape's bounds
        (not the points' own) lets collision pieces and samples follow the mesh exactly.

    Returns
    -------
    (n, 3) float64 deformed points.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {points.shape}")
    scale = np.asarray(deformation.scale, dtype=np.float64)
    out = points * scale
    z_low, z_high = float(z_bounds[0]) * scale[2], float(z_bounds[1]) * scale[2]
    if z_high - z_low <= 0:
        raise ValueError(f"z_bounds must span a positive height, got {z_bounds}")
    t = (out[:, 2] - z_low) / (z_high - z_low)
    out[:, :2] *= (1.0 + deformation.surface * t)[:, None]
    return out


def deform_vertices(vertices: np.ndarray, deformation: Deformation) -> tuple[np.ndarray, np.ndarray]:
    """Deform a shape's vertices and re-centre them on their bounding box.

    The canonical frame keeps its origin at the bounding-box centre (spec section 1),
    and F_sur can move that centre sideways, so the result is shifted back.

    Returns
    -------
    vertices : (n, 3) float64 deformed, re-centred vertices.
    offset : (3,) float64 the shift that was subtracted; apply ``deform_points(...) - offset``
        to anything attached to the shape.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    z_bounds = (float(vertices[:, 2].min()), float(vertices[:, 2].max()))
    deformed = deform_points(vertices, deformation, z_bounds)
    offset = 0.5 * (deformed.min(axis=0) + deformed.max(axis=0))
    return deformed - offset, offset


MAX_DRAWS = 10_000
"""Draws a deformation may take before its range is called unusable for a shape."""


@dataclass(frozen=True)
class DeformationRange:
    """A box of deformation parameters: every scale factor and eps in its interval."""

    scale: tuple[float, float]
    surface: tuple[float, float]

    def contains(self, scale: np.ndarray, surface: float) -> bool:
        lo, hi = self.scale
        return bool(np.all((scale >= lo) & (scale <= hi)) and self.surface[0] <= surface <= self.surface[1])


@dataclass(frozen=True)
class DeformationConfig:
    """Where instance deformations are drawn from.

    Training instances draw every parameter uniformly from ``train``. Held-out
    deformations (for categories with a single model, see README "Instance splits")
    draw from ``outer`` and are rejected while they fall inside ``train``, so at least
    one parameter of every held-out instance lies outside anything training saw.
    """

    train: DeformationRange = field(default_factory=lambda: DeformationRange((0.85, 1.15), (-0.15, 0.15)))
    outer: DeformationRange = field(default_factory=lambda: DeformationRange((0.75, 1.25), (-0.25, 0.25)))

    def sample(
        self,
        rng: np.random.Generator,
        symmetric: bool,
        held_out: bool,
        keeps_frame: Callable[[Deformation], bool] | None = None,
    ) -> Deformation:
        """Draw one deformation; ``symmetric`` ties a_x = a_y so round objects stay round.
        ``keeps_frame`` rejects draws whose deformed shape would have another canonical frame
        (a box stretched until its y outgrows its x): they are drawn again, up to
        ``MAX_DRAWS`` times."""
        box = self.outer if held_out else self.train
        for _ in range(MAX_DRAWS):
            scale = rng.uniform(box.scale[0], box.scale[1], size=3)
            if symmetric:
                scale[1] = scale[0]
            surface = float(rng.uniform(box.surface[0], box.surface[1]))
            if held_out and self.train.contains(scale, surface):
                continue
            drawn = Deformation(scale=(float(scale[0]), float(scale[1]), float(scale[2])), surface=surface)
            if keeps_frame is None or keeps_frame(drawn):
                return drawn
        raise ClutterShapeError(
            f"no deformation of the {'held-out' if held_out else 'training'} range in {MAX_DRAWS} draws keeps "
            "the shape's canonical frame (its sides are too alike for the frame's order)"
        )
