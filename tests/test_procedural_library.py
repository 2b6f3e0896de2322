"""Procedural instances as library models: built-in set, mixing with YCB, user files, scenes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import IDEAL, depth_to_mesh_mm

from clutter_shape.dataset.reader import load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.library import load_library
from clutter_shape.objects.procedural import load_ranges
from clutter_shape.objects.procedural_library import ProceduralLibraryConfig, generated_mesh, procedural_specs
from clutter_shape.sim.generate import generate_split
from clutter_shape.sim.sampling import choose_instance, pool_by_category


def _in_train_range(category: str, params: dict) -> bool:
    return all(p.in_train(params[p.name]) for p in load_ranges()[category].parameters)


def test_builtin_procedural_library_covers_every_category():
    library = load_library("procedural")
    assert len(library.models) == len(CATEGORY_NAMES) * 50
    names = [m.name for m in library.models]
    assert len(set(names)) == len(names)
    for category in CATEGORY_NAMES:
        models = [m for m in library.models if m.category == category]
        train = [m for m in models if m.split == "train"]
        test = [m for m in models if m.split == "test"]
        assert len(train) == 40 and len(test) == 10
        assert all(_in_train_range(category, m.procedural.params) for m in train)
        assert not any(_in_train_range(category, m.procedural.params) for m in test)
    # The draw is fixed by the seed: a second load lists the same instances.
    again = load_library("procedural")
    assert [m.procedural.to_json() for m in again.models] == [m.procedural.to_json() for m in library.models]


def test_growing_the_counts_keeps_the_earlier_instances():
    small = procedural_specs(ProceduralLibraryConfig(train_per_category=2, test_per_category=1, categories=("mug",)))
    large = procedural_specs(ProceduralLibraryConfig(train_per_category=5, test_per_category=3, categories=("mug",)))
    by_name = {name: spec.to_json() for name, _, spec in large}
    assert all(by_name[name] == spec.to_json() for name, _, spec in small)


def test_mixed_library_gives_each_source_half_of_a_category():
    library = load_library("ycb+procedural")
    ycb = load_library("ycb")
    assert [m.name for m in library.models[: len(ycb.models)]] == [m.name for m in ycb.models]
    assert [m.obj_id for m in library.models] == list(range(1, len(library.models) + 1))
    assert {m.source for m in library.models} == {"ycb", "procedural"}
    # Each source gets half of every category's draws, in the training and held-out pools.
    for instances in ("train", "test"):
        groups, rng = pool_by_category(library.instance_pool(instances)), np.random.default_rng(0)
        models = [choose_instance(rng, groups)[0] for _ in range(6000)]
        for category in CATEGORY_NAMES:
            drawn = [m for m in models if m.category == category]
            real = np.mean([m.source == "ycb" for m in drawn])
            assert real == pytest.approx(0.5, abs=0.08), (instances, category)
    record = library.to_json()
    assert set(record["procedural"]["ranges"]) == set(CATEGORY_NAMES)
    assert record["models"][-1]["procedural"]["params"]


def test_user_library_with_a_procedural_block(tmp_path):
    path = tmp_path / "shop.yaml"
    path.write_text("name: shop\nprocedural:\n  train: 2\n  test: 1\n  seed: 4\n  categories: [mug, can]\n")
    library = load_library(path)
    assert [m.category for m in library.models] == ["mug"] * 3 + ["can"] * 3
    mixed = load_library(f"ycb+{path}")
    assert len(mixed.models) == 35 + 6
    bad = tmp_path / "bad.yaml"
    bad.write_text("procedural:\n  train: 2\n  flavour: 3\n")
    with pytest.raises(ClutterShapeError, match="unknown keys: flavour"):
        load_library(bad)
    bad.write_text("procedural:\n  categories: [teapot]\n")
    with pytest.raises(ClutterShapeError, match="unknown category 'teapot'"):
        load_library(bad)
    with pytest.raises(ClutterShapeError, match="built-in libraries: ycb, procedural"):
        load_library("ycb+nowhere.yaml")


def test_generated_meshes_come_back_from_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CLUTTER_SHAPE_CACHE", str(tmp_path))
    _, _, spec = procedural_specs(ProceduralLibraryConfig(1, 0, categories=("cup",)))[0]
    first = generated_mesh(spec)
    assert len(list((tmp_path / "procedural").glob("*.npz"))) == 1
    second = generated_mesh(spec)
    assert np.array_equal(first.vertices, second.vertices) and np.array_equal(first.uv, second.uv)
    assert first.texture.tobytes() == second.texture.tobytes()
    assert len(second.pieces) == len(first.pieces) > 1
    # A damaged cache file is made again, not trusted.
    next((tmp_path / "procedural").glob("*.npz")).write_bytes(b"broken")
    assert np.array_equal(generated_mesh(spec).vertices, first.vertices)


def test_procedural_scene_depth_lies_on_the_generated_surfaces(tmp_path):
    """Generated meshes (seam vertices duplicated for their UVs, collision pieces made by
    the generators) simulate like any mesh: exact depth lies on the true surfaces."""
    path = tmp_path / "lib.yaml"
    path.write_text("procedural:\n  train: 2\n  test: 0\n  seed: 1\n  categories: [mug, bowl, bottle, banana]\n")
    root = tmp_path / "data"
    generate_split(
        root, "train", scenes=1, objects=(6, 6), seed=3, library_path=str(path), config=IDEAL, progress=False
    )
    scene = load_scene(root / "train" / "000000")
    assert scene.objects and all(o.source_model.startswith("procedural_") for o in scene.objects)
    d_mm = depth_to_mesh_mm(scene, load_library(path), per_view=300)
    assert len(d_mm) > 1000
    assert np.median(d_mm) <= 0.1
    assert np.percentile(d_mm, 95) <= 1.0
    manifest = json.loads((root / "dataset.json").read_text())
    assert manifest["library"]["procedural"]["config"]["train_per_category"] == 2
    assert "mug" in manifest["library"]["procedural"]["ranges"]


def test_templates_average_with_the_draw_shares():
    """A mixed library's template is the mean of what training draws: each source half."""
    from clutter_shape.shape.templates import _draw_shares

    library = load_library("ycb+procedural")
    mugs = [m for m in library.models if m.category == "mug" and m.split in ("train", "both")]
    shares = _draw_shares(mugs)
    assert sum(shares) == pytest.approx(1.0)
    assert shares[0] == pytest.approx(0.5)  # the one YCB mug
    assert shares[1:] == pytest.approx([0.5 / 40] * 40)
    assert _draw_shares(load_library("ycb").models[:4]) == pytest.approx([0.25] * 4)
