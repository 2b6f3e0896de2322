"""The surface fit after the box cage: the template's vertices move onto what was seen,
its unseen side stays where the template put it, and the mesh stays watertight."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from clutter_shape.shape.config import SurfaceFitConfig
from clutter_shape.shape.surface_fit import fit_surface


def _slab() -> trimesh.Trimesh:
    """A 10 x 10 x 1 cm box, subdivided so every face has vertices inside it."""
    box = trimesh.creation.box(extents=(0.10, 0.10, 0.01))
    for _ in range(4):
        box = box.subdivide()
    return box


def _face_points(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float], count: int, seed: int):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(*x, count), rng.uniform(*y, count), rng.uniform(*z, count)])


def test_the_seen_sides_move_onto_the_points_and_the_far_side_stays():
    """The truth is 6 mm wider in +x than the template; the cameras see its top and its +x
    side. The +x side moves out by 6 mm, the top stays on the top, and the bottom, 1 cm
    below the top's points (within reach of them), is not pulled up onto it: each point
    pulls only its nearest vertex."""
    slab = _slab()
    top = _face_points((-0.05, 0.056), (-0.05, 0.05), (0.005, 0.005), 3000, 0)
    side = _face_points((0.056, 0.056), (-0.05, 0.05), (-0.005, 0.005), 1500, 1)
    observed = np.concatenate([top, side]) + np.random.default_rng(2).normal(0, 0.0005, (4500, 3))
    fitted = fit_surface(slab.vertices, slab.faces, observed, SurfaceFitConfig(radius=0.015))
    mid_side = (np.abs(slab.vertices[:, 0] - 0.05) < 1e-9) & (np.abs(slab.vertices[:, 1]) < 0.03)
    mid_side &= np.abs(slab.vertices[:, 2]) < 0.0025  # away from the edges, whose normals lean
    assert mid_side.sum() > 10
    assert np.allclose(fitted[mid_side, 0], 0.056, atol=0.0015)
    mid_top = (np.abs(slab.vertices[:, 2] - 0.005) < 1e-9) & (np.abs(slab.vertices[:, 0]) < 0.03)
    assert np.allclose(fitted[mid_top, 2], 0.005, atol=0.001)
    bottom = np.abs(slab.vertices[:, 2] + 0.005) < 1e-9
    assert np.all(fitted[bottom, 2] < -0.004)
    moved = trimesh.Trimesh(fitted, slab.faces, process=False)
    assert moved.is_watertight and moved.volume > slab.volume


def test_points_out_of_reach_leave_the_template_as_it_was():
    slab = _slab()
    far = _face_points((0.2, 0.3), (0.2, 0.3), (0.2, 0.3), 100, 3)
    fitted = fit_surface(slab.vertices, slab.faces, far, SurfaceFitConfig(radius=0.01))
    assert np.array_equal(fitted, slab.vertices)
    assert np.array_equal(fit_surface(slab.vertices, slab.faces, np.zeros((0, 3)), SurfaceFitConfig()), slab.vertices)


def test_smoothness_averages_the_sensor_noise():
    """Points on the template's own top face, with 2 mm noise: the fitted top is flatter than
    the noise, and flatter with more smoothness."""
    slab = _slab()
    top = _face_points((-0.05, 0.05), (-0.05, 0.05), (0.005, 0.005), 4000, 4)
    top[:, 2] += np.random.default_rng(5).normal(0, 0.002, len(top))
    mid_top = (np.abs(slab.vertices[:, 2] - 0.005) < 1e-9) & (np.abs(slab.vertices[:, 0]) < 0.04)
    spread = {
        s: float(np.std(fit_surface(slab.vertices, slab.faces, top, SurfaceFitConfig(smoothness=s))[mid_top, 2]))
        for s in (0.0, 2.0, 8.0)
    }
    assert spread[8.0] < spread[2.0] < spread[0.0] < 0.002


def test_settings_that_leave_the_system_undefined_are_refused():
    bad_settings = ({"decay": 0.0}, {"radius": 0.0}, {"count_cap": 0.0}, {"smoothness": -1.0}, {"smoothness": np.inf})
    for bad in (*bad_settings, {"decay": np.nan}):
        with pytest.raises(ValueError, match="surface fit needs"):
            SurfaceFitConfig(**bad)
