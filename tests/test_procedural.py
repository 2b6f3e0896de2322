"""Procedural generators: real meshes for every category, train and held-out parameters."""

from __future__ import annotations

import colorsys
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.canonical import axis_spread, canonical_transform, frame_rules_hold
from clutter_shape.objects.categories import CATEGORY_NAMES, get_category
from clutter_shape.objects.procedural import (
    PROCEDURAL_CATEGORIES,
    ParameterRanges,
    ProceduralMesh,
    generate,
    load_ranges,
    sample_parameters,
)
from clutter_shape.objects.procedural.texture import make_texture

SEEDS = (0, 1)
CONCAVE = tuple(name for name in PROCEDURAL_CATEGORIES if get_category(name).concave)


def _instances(category: str) -> list[tuple[dict[str, float], int, ProceduralMesh]]:
    out = []
    for held_out in (False, True):
        for seed in SEEDS:
            params = sample_parameters(category, np.random.default_rng([seed, int(held_out)]), held_out)
            out.append((params, seed, generate(category, params, seed)))
    return out


@pytest.fixture(scope="module")
def meshes() -> dict[str, list[tuple[dict[str, float], int, ProceduralMesh]]]:
    return {category: _instances(category) for category in PROCEDURAL_CATEGORIES}


def _welded(mesh: ProceduralMesh) -> trimesh.Trimesh:
    welded = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    welded.merge_vertices(merge_tex=True, merge_norm=True)
    return welded


def _outside_distance(points: np.ndarray, equations: np.ndarray) -> np.ndarray:
    """Largest signed plane distance: <= 0 inside the hull, a lower bound of the distance outside."""
    return (points @ equations[:, :3].T + equations[:, 3]).max(axis=1)


def _first_hit_below(mesh: trimesh.Trimesh, x: float, y: float) -> float:
    """Height of the highest surface point straight below (x, y) (a downward ray from above)."""
    tri = mesh.triangles
    a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    p = np.array([x, y])
    det = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(det) > 1e-14
    det = np.where(ok, det, 1.0)
    l1 = ((b[:, 1] - c[:, 1]) * (p[0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (p[1] - c[:, 1])) / det
    l2 = ((c[:, 1] - a[:, 1]) * (p[0] - c[:, 0]) + (a[:, 0] - c[:, 0]) * (p[1] - c[:, 1])) / det
    l3 = 1.0 - l1 - l2
    inside = ok & (l1 >= 0) & (l2 >= 0) & (l3 >= 0)
    z = l1 * tri[:, 0, 2] + l2 * tri[:, 1, 2] + l3 * tri[:, 2, 2]
    assert inside.any(), "the vertical ray misses the mesh"
    return float(z[inside].max())


def test_categories_match_project_order() -> None:
    assert PROCEDURAL_CATEGORIES == CATEGORY_NAMES


@pytest.mark.parametrize("category", PROCEDURAL_CATEGORIES)
def test_solid_closed_and_in_canonical_frame(meshes, category: str) -> None:
    for params, seed, mesh in meshes[category]:
        assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64 and mesh.uv.dtype == np.float64
        assert mesh.uv.shape == (len(mesh.vertices), 2)
        welded = _welded(mesh)
        assert welded.is_watertight, (category, seed, params)
        assert welded.is_winding_consistent, (category, seed, params)
        assert welded.volume > 0, (category, seed, params)
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        assert np.abs(0.5 * (lo + hi)).max() < 1e-6
        extent = hi - lo
        assert np.all(extent >= 0.01) and np.all(extent <= 0.28), (category, extent)
        spread = axis_spread(welded)
        assert frame_rules_hold(category, extent, spread), (category, extent, spread)


@pytest.mark.parametrize("category", CONCAVE)
def test_containers_hollow_and_open(meshes, category: str) -> None:
    for _, seed, mesh in meshes[category]:
        welded = _welded(mesh)
        assert welded.volume < 0.6 * welded.convex_hull.volume, (category, seed)
        top = mesh.vertices[:, 2].max()
        bottom = mesh.vertices[:, 2].min()
        rim = mesh.vertices[mesh.vertices[:, 2] > top - 0.001]
        cx, cy = rim[:, :2].mean(axis=0)
        hit = _first_hit_below(welded, cx, cy)
        assert hit < bottom + 0.5 * (top - bottom), (category, seed, hit, bottom, top)


def test_bananas_are_in_the_frame_the_library_rule_gives(meshes) -> None:
    """A generated banana is where ``canonical_transform`` (the ``banana`` rule) puts it:
    no turn, at most the few degrees by which welding the seam moves the tips."""
    for _, seed, mesh in meshes["banana"]:
        rotation = canonical_transform(_welded(mesh), "banana")[:3, :3]
        assert rotation[0, 0] > np.cos(np.radians(6)) and rotation[2, 2] > 0.999, seed


def test_mug_handle_points_along_plus_x(meshes) -> None:
    for _, _, mesh in meshes["mug"]:
        welded = _welded(mesh)
        centroid = welded.center_mass
        radial = np.linalg.norm(mesh.vertices[:, :2] - centroid[:2], axis=1)
        assert mesh.vertices[np.argmax(radial), 0] > 0


@pytest.mark.parametrize("category", CONCAVE)
def test_collision_pieces_cover_and_leave_opening(meshes, category: str) -> None:
    for _, seed, mesh in meshes[category]:
        assert mesh.pieces is not None and len(mesh.pieces) >= 12
        equations = []
        for piece in mesh.pieces:
            assert piece.dtype == np.float64 and piece.ndim == 2 and piece.shape[1] == 3
            hull = ConvexHull(piece)
            assert hull.volume > 1e-9
            equations.append(hull.equations)
        welded = _welded(mesh)
        samples, _ = trimesh.sample.sample_surface(welded, 1500, seed=seed)
        distance = np.min([_outside_distance(samples, eq) for eq in equations], axis=0)
        assert distance.max() < 0.002, (category, seed, distance.max())
        top = mesh.vertices[:, 2].max()
        rim = mesh.vertices[mesh.vertices[:, 2] > top - 0.001]
        opening = np.array([[*rim[:, :2].mean(axis=0), top - 0.004]])
        assert all(_outside_distance(opening, eq)[0] > 0 for eq in equations), category


def test_convex_categories_have_no_pieces(meshes) -> None:
    for category in PROCEDURAL_CATEGORIES:
        if category not in CONCAVE:
            assert all(mesh.pieces is None for _, _, mesh in meshes[category])


@pytest.mark.parametrize("category", PROCEDURAL_CATEGORIES)
def test_uv_finite_and_seam_free(meshes, category: str) -> None:
    for _, _, mesh in meshes[category]:
        assert np.isfinite(mesh.uv).all()
        assert mesh.uv.min() >= 0.0 and mesh.uv.max() <= 1.0
        face_u = mesh.uv[mesh.faces, 0]
        assert (face_u.max(axis=1) - face_u.min(axis=1)).max() <= 0.5


def test_generation_is_deterministic(meshes) -> None:
    for category in PROCEDURAL_CATEGORIES:
        params, seed, first = meshes[category][0]
        again = generate(category, params, seed)
        np.testing.assert_array_equal(first.vertices, again.vertices)
        np.testing.assert_array_equal(first.faces, again.faces)
        np.testing.assert_array_equal(first.uv, again.uv)
        assert first.texture.tobytes() == again.texture.tobytes()
        other = generate(category, params, seed + 100)
        assert other.texture.tobytes() != first.texture.tobytes()


def test_texture_is_category_blind(meshes) -> None:
    """A texture is a function of the seed alone, and base hues cover the colour wheel."""
    for seed_index, seed in enumerate(SEEDS):
        reference = meshes[PROCEDURAL_CATEGORIES[0]][seed_index]
        assert reference[1] == seed
        for category in PROCEDURAL_CATEGORIES[1:]:
            assert meshes[category][seed_index][2].texture.tobytes() == reference[2].texture.tobytes()
    for _, _, mesh in meshes["box"]:
        assert mesh.texture.mode == "RGB"
        assert np.asarray(mesh.texture).reshape(-1, 3).std(axis=0).max() > 1.0
    hues = []
    for seed in range(64):
        pixels = np.asarray(make_texture(np.random.default_rng([seed, 0]), tile=32), dtype=np.float64) / 255
        mean = pixels.reshape(-1, 3).mean(axis=0)
        hues.append(colorsys.rgb_to_hsv(*mean)[0])
    resultant = np.abs(np.mean(np.exp(2j * np.pi * np.array(hues))))
    assert resultant < 0.4


def test_texture_periodic_in_u(meshes) -> None:
    image = np.asarray(meshes["can"][0][2].texture)
    half = image.shape[1] // 2
    np.testing.assert_array_equal(image[:, :half], image[:, half:])


def test_sample_parameters_respects_ranges() -> None:
    ranges = load_ranges()
    for category in PROCEDURAL_CATEGORIES:
        spec = ranges[category]
        for seed in range(20):
            train = sample_parameters(category, np.random.default_rng(seed), held_out=False)
            assert set(train) == set(spec.names)
            assert all(p.train[0] <= train[p.name] <= p.train[1] for p in spec.parameters)
            held = sample_parameters(category, np.random.default_rng(seed), held_out=True)
            assert all(p.test[0] <= held[p.name] <= p.test[1] for p in spec.parameters)
            assert any(not p.in_train(held[p.name]) for p in spec.parameters), (category, held)
            for p in spec.parameters:
                if p.integer:
                    assert held[p.name] == round(held[p.name])
        assert sample_parameters(category, np.random.default_rng(5), True) == sample_parameters(
            category, np.random.default_rng(5), True
        )


def test_ranges_are_json_and_round_trip() -> None:
    ranges = load_ranges()
    assert set(ranges) == set(PROCEDURAL_CATEGORIES)
    for category, spec in ranges.items():
        data = json.loads(json.dumps(spec.to_json()))
        assert ParameterRanges.from_json(category, data) == spec


def test_bad_requests_raise_clutter_shape_error() -> None:
    with pytest.raises(ClutterShapeError, match="known: box, tall_box"):
        generate("teapot", {}, 0)
    with pytest.raises(ClutterShapeError, match="known"):
        sample_parameters("teapot", np.random.default_rng(0), False)
    params = sample_parameters("can", np.random.default_rng(0), False)
    with pytest.raises(ClutterShapeError, match="missing radius"):
        generate("can", {k: v for k, v in params.items() if k != "radius"}, 0)
    with pytest.raises(ClutterShapeError, match="unknown spout"):
        generate("can", {**params, "spout": 1.0}, 0)


@pytest.mark.parametrize("held_out", [False, True])
def test_spray_bottles_have_a_head_and_the_bottle_frame(held_out: bool) -> None:
    """Bottle style 2: a closed solid in the frame ``canonical_transform`` gives it (z along
    the body towards the head, x the wider side, whichever way the head points), taller than
    its body by the neck and head, and both nozzle directions occur."""
    rng = np.random.default_rng(int(held_out))
    axes = set()
    for trial in range(40):
        params = sample_parameters("bottle", rng, held_out)
        if round(params["style"]) != 2:
            continue
        mesh = generate("bottle", params, trial)
        welded = _welded(mesh)
        assert welded.is_watertight and welded.is_winding_consistent and welded.volume > 0, params
        rotation = canonical_transform(welded, "bottle")[:3, :3]  # welding moves the tightest box a little
        assert np.degrees(np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1, 1))) < 3.0, (params, rotation)
        height = np.ptp(mesh.vertices[:, 2])
        body = params["body_height"] + params["shoulder_height"]
        assert height >= body + params["neck_height"] + 0.5 * params["head_height"], (height, params)
        axes.add(round(params["nozzle_axis"]))
        if len(axes) == 2 and trial >= 10:
            break
    assert axes == {0, 1}
