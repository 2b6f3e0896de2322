"""Collision shapes: cached V-HACD pieces for concave models, keyed by mesh content."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from clutter_shape.objects import collision
from clutter_shape.objects.collision import DecompositionConfig, collision_pieces, mesh_key
from clutter_shape.objects.library import load_library


@pytest.fixture(scope="module")
def mug():
    library = load_library()
    return library.mesh(library.model_by_name("025_mug"))


def test_decomposition_is_cached_by_content(mug, tmp_path, monkeypatch):
    monkeypatch.setenv("CLUTTER_SHAPE_CACHE", str(tmp_path))
    pieces = collision_pieces(mug.vertices, mug.faces, concave=True)
    files = list((tmp_path / "collision").glob("*.npz"))
    assert len(files) == 1 and files[0].stem == mesh_key(mug.vertices, mug.faces, DecompositionConfig())
    assert len(pieces) >= 8

    def no_vhacd(*args, **kwargs):
        raise AssertionError("V-HACD ran although the cache holds the pieces")

    monkeypatch.setattr(collision, "_run_vhacd", no_vhacd)
    again = collision_pieces(mug.vertices, mug.faces, concave=True)
    assert len(again) == len(pieces) and all(np.array_equal(a, b) for a, b in zip(again, pieces, strict=True))
    moved = mug.vertices + np.array([0.001, 0.0, 0.0])
    assert mesh_key(moved, mug.faces, DecompositionConfig()) != files[0].stem


def test_corrupt_cache_entry_is_rebuilt(mug, tmp_path, monkeypatch):
    monkeypatch.setenv("CLUTTER_SHAPE_CACHE", str(tmp_path))
    entry = tmp_path / "collision" / f"{mesh_key(mug.vertices, mug.faces, DecompositionConfig())}.npz"
    entry.parent.mkdir(parents=True)
    entry.write_bytes(b"garbage")
    assert len(collision_pieces(mug.vertices, mug.faces, concave=True)) >= 8


def test_mug_pieces_keep_the_opening_open(mug):
    pieces = collision_pieces(mug.vertices, mug.faces, concave=True)
    lo, hi = mug.vertices.min(axis=0), mug.vertices.max(axis=0)
    body_centre = mug.vertices[mug.vertices[:, 0] < lo[0] + 0.09].mean(axis=0)  # away from the handle
    inside = np.array([[body_centre[0], body_centre[1], hi[2] - 0.02]])  # in the cup, below the rim
    solid = np.array([[body_centre[0], body_centre[1], lo[2] + 0.003]])  # in the base
    assert not any(Delaunay(p).find_simplex(inside)[0] >= 0 for p in pieces)
    assert any(Delaunay(p).find_simplex(solid)[0] >= 0 for p in pieces)
    union_lo = np.min([p.min(axis=0) for p in pieces], axis=0)
    union_hi = np.max([p.max(axis=0) for p in pieces], axis=0)
    assert np.allclose(union_lo, lo, atol=0.004) and np.allclose(union_hi, hi, atol=0.004)


def test_convex_models_use_one_hull():
    library = load_library()
    can = library.mesh(library.model_by_name("002_master_chef_can"))
    pieces = collision_pieces(can.vertices, can.faces, concave=False)
    assert len(pieces) == 1 and len(pieces[0]) < len(can.vertices)
