"""Pose hypotheses checked against every camera: the free space the depth images measured.

A partial cloud cannot tell a mug whose handle points away from every camera from one whose
handle points at the table behind it, nor a bottle standing on its cap from one on its base
when only its middle was seen. The cameras can: each measured depth says that nothing lies
between the camera and that depth. A hypothesis draws its deformed template into every view
(its surface samples splatted at their pixels, which is enough at the samples' density) and
pays for every sample that sits in front of the measured depth there by more than a margin:
surface where the camera saw through. Surface behind the measured depth costs nothing (an
occluder, or the object's own far side), and so does surface where a view measured nothing.

The cost is a mean over the samples of the squared violation (cm^2, each capped), the worst
view counting for each sample, so it adds to the fit's own score (``pose.joint_fit``) in the
same units.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from clutter_shape.geometry.camera import Camera

CM = 100.0


@dataclass(frozen=True, eq=False)
class DepthView:
    """One calibrated depth image: what a pose hypothesis is checked against."""

    camera: Camera
    depth: np.ndarray
    """(height, width) float metres along the optical axis; 0 where nothing was measured."""


@dataclass(frozen=True)
class FreeSpaceConfig:
    """How a hypothesis pays for surface in front of the measured depth."""

    weight: float = 1.0
    """Weight of the free-space cost (cm^2) against the fit's score (cm^2); 0 turns it off."""
    margin: float = 0.01
    """Metres a surface sample may lie in front of the measured depth without cost: the
    sensor's noise and a sample splatted onto its silhouette's neighbour pixel."""
    cap: float = 0.03
    """Metres at which one sample's violation stops growing (a wrong guess is wrong enough)."""
    samples: int = 256
    """Surface samples drawn into the views per hypothesis."""

    def __post_init__(self) -> None:
        if not (self.weight >= 0 and self.margin >= 0 and self.cap > 0 and self.samples > 0):
            raise ValueError(f"free-space settings out of range: {self}")


def depth_views(views: Iterable[object]) -> list[DepthView]:
    """The calibrated depth images of a scene's views (anything with ``camera`` and ``depth``)."""
    return [DepthView(view.camera, view.depth) for view in views]  # type: ignore[attr-defined]


def free_space_cost(views: list[DepthView], surfaces: np.ndarray, config: FreeSpaceConfig) -> np.ndarray:
    """(k,) the free-space cost (cm^2) of k hypotheses' surface samples (k, s, 3), world metres.

    Each sample is projected into every view; where it lands inside the image on a measured
    pixel and lies more than ``config.margin`` in front of the measurement, it violates by the
    excess (capped at ``config.cap``); a sample's violation is its worst view's.
    """
    surfaces = np.asarray(surfaces, dtype=np.float64)
    k, s, _ = surfaces.shape
    flat = surfaces.reshape(-1, 3)
    worst = np.zeros(len(flat))
    for view in views:
        height, width = view.depth.shape
        uv, z = view.camera.project(flat)
        with np.errstate(invalid="ignore"):
            u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
            inside = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
        rows, cols = v[inside].astype(np.int64), u[inside].astype(np.int64)
        measured = view.depth[rows, cols]
        excess = np.where(measured > 0, measured - z[inside] - config.margin, 0.0)
        violation = np.zeros(len(flat))
        violation[inside] = np.clip(excess, 0.0, config.cap)
        worst = np.maximum(worst, violation)
    return (worst.reshape(k, s) * CM) ** 2 @ np.full(s, 1.0 / s)
