"""The box-cage deformation against the paper's equations."""

from __future__ import annotations

import numpy as np

from clutter_shape.objects.deformation import Deformation, deform_points, deform_vertices


def test_scale_then_surface_matches_the_equations():
    vertices = np.array([[0.1, 0.2, -0.5], [0.3, -0.1, 0.5], [-0.2, 0.05, 0.0]])
    d = Deformation(scale=(2.0, 0.5, 1.5), surface=0.4)
    out = deform_points(vertices, d, z_bounds=(-0.5, 0.5))
    scaled = vertices * [2.0, 0.5, 1.5]  # F_sca
    z_low, z_high = -0.75, 0.75  # V_z range after F_sca
    for i, v in enumerate(scaled):
        t = (v[2] - z_low) / (z_high - z_low)
        expected = [v[0] + 0.4 * t * v[0], v[1] + 0.4 * t * v[1], v[2]]  # F_sur
        assert np.allclose(out[i], expected)
    # The bottom face keeps its size, the top grows by (1 + eps).
    assert np.allclose(out[0, :2], scaled[0, :2])
    assert np.allclose(out[1, :2], scaled[1, :2] * 1.4)


def test_identity_and_pure_scale():
    rng = np.random.default_rng(1)
    vertices = rng.uniform(-0.05, 0.05, size=(200, 3))
    same, offset = deform_vertices(vertices, Deformation())
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    assert np.allclose(same, vertices - centre) and np.allclose(offset, centre)
    scaled, _ = deform_vertices(vertices, Deformation(scale=(1.2, 0.9, 1.1)))
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    assert np.allclose(scaled.max(axis=0) - scaled.min(axis=0), extent * [1.2, 0.9, 1.1])


def test_deformed_vertices_are_recentred_and_pieces_follow():
    vertices = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 3.0) for z in (-1.0, 1.0)]) * 0.05
    d = Deformation(scale=(1.0, 1.0, 1.0), surface=-0.3)
    out, offset = deform_vertices(vertices, d)
    assert np.allclose(0.5 * (out.min(axis=0) + out.max(axis=0)), 0.0)
    # Any point attached to the shape moves like the vertices it coincides with.
    attached = deform_points(vertices[:3], d, (vertices[:, 2].min(), vertices[:, 2].max())) - offset
    assert np.allclose(attached, out[:3])


def test_deformation_json_round_trip():
    d = Deformation(scale=(0.9, 0.9, 1.2), surface=-0.1)
    assert Deformation.from_json(d.to_json()) == d
