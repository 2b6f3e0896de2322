"""The torch box-cage deformation against the paper's equations, sampling and templates."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from clutter_shape.geometry.chamfer import chamfer_torch as chamfer
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.deformation import Deformation, deform_vertices
from clutter_shape.objects.library import load_library
from clutter_shape.shape.config import TemplateConfig
from clutter_shape.shape.deform import SurfaceSampler, deform
from clutter_shape.shape.templates import (
    Template,
    aligned_by_group,
    build_template,
    distinct_turns,
    half_turns_of,
    load_templates,
    save_templates,
    template_category,
    variant_models,
)


def paper_deformation(v: np.ndarray, alpha: np.ndarray, eps: float) -> np.ndarray:
    """F_sur(F_sca(V)) written out from the paper's equations, vertex by vertex."""
    scaled = np.array([[alpha[0] * x, alpha[1] * y, alpha[2] * z] for x, y, z in v])
    z_low, z_high = scaled[:, 2].min(), scaled[:, 2].max()
    out = []
    for x, y, z in scaled:
        t = eps * (z - z_low) / (z_high - z_low)
        out.append([x + t * x, y + t * y, z])
    out = np.array(out)
    return out - 0.5 * (out.min(axis=0) + out.max(axis=0))  # the canonical origin is the box centre


def test_torch_deformation_follows_the_equations_and_the_simulator():
    rng = np.random.default_rng(0)
    vertices = rng.uniform(-0.05, 0.05, (200, 3))
    alpha, eps = np.array([1.2, 0.8, 1.1]), 0.2
    expected = paper_deformation(vertices, alpha, eps)
    got = deform(torch.from_numpy(vertices), torch.from_numpy(alpha[None]), torch.tensor([eps]))[0].numpy()
    assert np.allclose(got, expected, atol=1e-12)
    simulator, _ = deform_vertices(vertices, Deformation(scale=tuple(alpha), surface=eps))
    assert np.allclose(got, simulator, atol=1e-12)
    # eps widens the top face by (1 + eps) and leaves the bottom face alone.
    flat = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * 0.05
    top = deform(torch.from_numpy(flat), torch.ones(1, 3, dtype=torch.float64), torch.tensor([0.5]))[0].numpy()
    assert np.allclose(np.ptp(top[flat[:, 2] > 0, 0]), 1.5 * np.ptp(top[flat[:, 2] < 0, 0]))


@pytest.fixture(scope="module")
def mug():
    return load_templates()["mug"]


def test_samples_are_uniform_on_the_deformed_mesh(mug):
    sampler = SurfaceSampler(torch.from_numpy(mug.faces), 20000, seed=1)
    vertices = deform(torch.from_numpy(mug.vertices).double(), torch.tensor([[1.0, 1.0, 1.0]]), torch.tensor([0.8]))
    points = sampler(vertices)[0].numpy()
    mesh = trimesh.Trimesh(vertices[0].numpy(), mug.faces, process=False)
    upper = mesh.triangles_center[:, 2] > 0
    area_share = mesh.area_faces[upper].sum() / mesh.area
    assert abs(np.mean(points[:, 2] > 0) - area_share) < 0.02  # F_sur enlarged the top: samples follow
    assert np.all(np.isfinite(points))


def test_gradients_recover_a_deformation(mug):
    """Fit alpha and eps by gradient descent on the chamfer distance to a deformed template:
    the gradients through the fixed barycentric samples lead back to the true parameters."""
    faces = torch.from_numpy(mug.faces)
    template = torch.from_numpy(mug.vertices)
    truth = SurfaceSampler(faces, 2048, seed=5)(deform(template, torch.tensor([[1.3, 0.8, 1.1]]), torch.tensor([0.2])))
    log_alpha = torch.zeros(1, 3, requires_grad=True)
    eps = torch.zeros(1, requires_grad=True)
    sampler = SurfaceSampler(faces, 1024, seed=0)
    optimizer = torch.optim.Adam([log_alpha, eps], lr=0.02)
    for _ in range(250):
        loss = chamfer(sampler(deform(template, log_alpha.exp(), eps)) * 100, truth * 100).mean()
        optimizer.zero_grad()
        loss.backward()
        assert (log_alpha.grad.abs().min() > 0 and eps.grad.abs() > 0) or loss < 1e-3
        optimizer.step()
    assert np.allclose(log_alpha.exp().detach().numpy(), [1.3, 0.8, 1.1], atol=0.03)
    assert abs(float(eps.detach()) - 0.2) < 0.03


def test_shipped_templates_are_watertight_means_of_the_training_models():
    templates = load_templates()
    library, procedural = load_library(), load_library("procedural")
    variants = {f"{v.category}.{v.name}": v for v in TemplateConfig().variants}
    assert set(templates) == set(CATEGORY_NAMES) | set(variants)
    for name, template in templates.items():
        mesh = template.mesh
        assert template.key == name and template.category == template_category(name)
        assert mesh.is_watertight and len(template.vertices) <= 2000, name
        assert np.allclose(mesh.bounds.sum(axis=0), 0, atol=1e-6), name  # centred bounding box
        if name in variants:
            training = variant_models(procedural, variants[name])
            assert len(training) >= 5 and all(m.split == "train" for m in training)
            mean_extent = np.mean([procedural.mesh(m).extent for m in training], axis=0)
            assert np.allclose(template.extent, mean_extent, rtol=0.12, atol=0.002), (name, template.extent)
            continue
        training = [m for m in library.models if m.category == name and m.split in ("train", "both")]
        mean_extent = np.mean([library.mesh(m).extent for m in training], axis=0)
        assert np.allclose(template.extent, mean_extent, rtol=0.12, atol=0.002), (name, template.extent, mean_extent)


def test_template_of_two_boxes_and_of_two_thin_tubes():
    small, large = trimesh.creation.box((0.06, 0.04, 0.02)), trimesh.creation.box((0.10, 0.06, 0.04))
    box = build_template("box", [small, large])
    assert box.mesh.is_watertight
    assert np.allclose(box.extent, [0.08, 0.05, 0.03], atol=0.002)
    assert box.mesh.volume == pytest.approx(0.08 * 0.05 * 0.03, rel=0.12)
    # Walls 2 mm thick at radii 3 and 4 cm: stretched to the mean box first, they line up,
    # so the mean keeps a thin open tube (a hole through it: Euler characteristic 0).
    tubes = [trimesh.creation.annulus(r_min=r - 0.002, r_max=r, height=0.06) for r in (0.03, 0.04)]
    tube = build_template("cup", tubes)
    assert tube.mesh.is_watertight and tube.mesh.euler_number == 0
    assert np.allclose(tube.extent, [0.07, 0.07, 0.06], atol=0.004)  # the shell adds about a cell
    radii = np.linalg.norm(tube.vertices[:, :2], axis=1)
    assert radii.min() > 0.030  # hollow: no vertex near the axis


def test_refinement_fits_the_observed_side(mug):
    """Test-time fitting from the undeformed template towards a deformed mug seen from one
    side only: the fitted shape is closer to the whole true shape than the start, and the
    prior keeps a zero-step fit where it started."""
    from clutter_shape.shape.config import RefineFitConfig
    from clutter_shape.shape.refine import refine_parameters
    from clutter_shape.shape.regressor import TemplateBank

    bank = TemplateBank({"mug": mug}, 64, 512)
    template = torch.from_numpy(mug.vertices)
    truth = SurfaceSampler(torch.from_numpy(mug.faces), 4096, seed=3)(
        deform(template, torch.tensor([[1.2, 0.9, 1.1]]), torch.tensor([0.2]))
    )
    seen = truth[:, truth[0, :, 1] < 0][:, :400]  # the half facing the camera
    start = torch.ones(1, 3), torch.zeros(1)
    config = RefineFitConfig(steps=40, learning_rate=0.04, prior=0.1)
    alpha, eps = refine_parameters(bank, ["mug"], seen, *start, "full", config, (1 / 3, 3.0), 0.5)
    before = chamfer(SurfaceSampler(torch.from_numpy(mug.faces), 4096)(deform(template, *start)) * 100, truth * 100)
    after = chamfer(SurfaceSampler(torch.from_numpy(mug.faces), 4096)(deform(template, alpha, eps)) * 100, truth * 100)
    assert float(after) < 0.5 * float(before)
    assert float(eps) > 0.05  # the top face grew, as it did in the truth
    same = refine_parameters(bank, ["mug"], seen, *start, "full", RefineFitConfig(steps=0), (1 / 3, 3.0), 0.5)
    assert torch.equal(same[0], start[0]) and torch.equal(same[1], start[1])
    scale_only = refine_parameters(bank, ["mug"], seen, *start, "scale", config, (1 / 3, 3.0), 0.5)
    assert float(scale_only[1]) == 0.0  # the scale head never touches eps


def test_template_variants_round_trip_by_key(tmp_path):
    """A variant is saved and loaded under ``<category>.<variant>``, beside its category's
    main template, and the bank lists the main one first."""
    from clutter_shape.shape.regressor import TemplateBank

    shipped = load_templates()
    sprayer = shipped["bottle.sprayer"]
    assert sprayer.category == "bottle" and sprayer.variant == "sprayer"
    kept = {"bottle.sprayer": sprayer, "bottle": shipped["bottle"], "can": shipped["can"]}
    save_templates(tmp_path, kept, {"note": "test"})
    loaded = load_templates(tmp_path)
    assert set(loaded) == set(kept)
    assert loaded["bottle.sprayer"].variant == "sprayer" and loaded["bottle"].variant == ""
    assert np.array_equal(loaded["bottle.sprayer"].faces, sprayer.faces)
    bank = TemplateBank(loaded, 32, 64)
    assert bank.keys_of("bottle") == ["bottle", "bottle.sprayer"] and bank.keys_of("can") == ["can"]
    assert "bottle" in bank and "mug" not in bank and bank.category_of("bottle.sprayer") == "bottle"
    assert Template("bottle", sprayer.vertices, sprayer.faces).key == "bottle"


def _seen_from(points: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The points whose outward side faces ``direction`` (a crude one-camera view of a convex-ish shape)."""
    centred = points - points.mean(axis=0)
    return points[centred @ direction > -0.2 * np.abs(centred @ direction).max()]


@pytest.mark.parametrize("style", [0, 2])
def test_the_template_fit_prefers_the_template_of_the_seen_shape(style):
    """Points seen of a procedural round bottle (style 0) or spray bottle (style 2), in the
    canonical frame: each bottle template stretched to their box, the fit score
    (``refine.template_fit``) is lower for the template of the shape's own kind, both when
    the other template grows a head where nothing was seen and when it misses one."""
    from clutter_shape.objects.procedural import generate, sample_parameters
    from clutter_shape.shape.config import TemplateChoiceConfig
    from clutter_shape.shape.refine import template_fit
    from clutter_shape.shape.regressor import TemplateBank

    templates = load_templates()
    bank = TemplateBank({k: templates[k] for k in ("bottle", "bottle.sprayer")}, 32, 512)
    rng = np.random.default_rng(5)
    wins = 0
    for trial in range(4):
        while True:
            params = sample_parameters("bottle", rng, held_out=True)
            if round(params["style"]) == style:
                break
        mesh = generate("bottle", params, trial)
        shape = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        points = trimesh.sample.sample_surface(shape, 3000, seed=trial)[0]
        seen = _seen_from(points, np.array([-0.6, -0.5, 0.6]))[:400]
        observed = torch.from_numpy(seen[None].astype(np.float32))
        scores = {}
        for key in bank.keys_of("bottle"):
            alpha = torch.from_numpy((np.ptp(points, axis=0) / templates[key].extent)[None].astype(np.float32))
            scores[key] = float(template_fit(bank, key, observed, alpha, torch.zeros(1), TemplateChoiceConfig())[0])
        own = "bottle.sprayer" if style == 2 else "bottle"
        wins += min(scores, key=scores.get) == own
    assert wins >= 3


def test_training_pairs_each_instance_with_its_nearest_template():
    """``train.nearest_templates``: a held-out round bottle trains on the bottle template, a
    held-out spray bottle on the sprayer variant, a can on the only can template."""
    from clutter_shape.objects.procedural import generate, sample_parameters
    from clutter_shape.shape.samples import ShapeSample
    from clutter_shape.shape.train import nearest_templates

    rng = np.random.default_rng(11)
    samples = []
    for category, style in (("bottle", 0), ("bottle", 2), ("bottle", 2), ("bottle", 1), ("can", None)):
        while True:
            params = sample_parameters(category, rng, held_out=True)
            if style is None or round(params["style"]) == style:
                break
        mesh = generate(category, params, len(samples))
        truth = trimesh.sample.sample_surface(trimesh.Trimesh(mesh.vertices, mesh.faces), 2048, seed=0)[0]
        samples.append(ShapeSample("s", len(samples), category, truth[:100].astype(np.float32), truth))
    pairs = nearest_templates(samples, load_templates())
    keys = [key for key, _ in pairs]
    assert keys[:3] == ["bottle", "bottle.sprayer", "bottle.sprayer"] and keys[3] in ("bottle", "bottle.sprayer")
    assert keys[4] == "can"
    # The sprayer turned end for end about its axis pairs with the sprayer turned the other way.
    turned = [ShapeSample("s", 9, "bottle", s.observed * TURN_Z_SIGNS, s.truth * TURN_Z_SIGNS) for s in samples[1:3]]
    again = nearest_templates(turned, load_templates())
    for (key, turn), (key_turned, turn_turned) in zip(pairs[1:3], again, strict=True):
        assert key == key_turned == "bottle.sprayer" and np.array_equal(turn * TURN_Z_SIGNS, turn_turned)
    assert all(np.array_equal(turn, [1, 1, 1]) for _, turn in pairs[4:])  # no turn changes a can's template


def test_variant_templates_average_the_procedural_instances_of_their_style():
    """``build_variant_templates`` on a coarse grid: the sprayer variant is a closed mesh of
    the 21 procedural training spray bottles, about their mean box; a variant that no
    instance matches is a one-line error."""
    from clutter_shape.errors import ClutterShapeError
    from clutter_shape.shape.config import TemplateVariant
    from clutter_shape.shape.templates import build_variant_templates

    coarse = TemplateConfig(grid=20, surface_samples=5000, max_vertices=800)
    templates, sources = build_variant_templates(coarse)
    sprayer = templates["bottle.sprayer"]
    assert set(templates) == {"bottle.sprayer"} and sprayer.variant == "sprayer"
    assert sprayer.mesh.is_watertight and len(sprayer.vertices) <= 800
    procedural = load_library("procedural")
    models = [m for m in procedural.models if m.name in set(sources["bottle.sprayer"])]
    assert len(models) == 21 and all(round(m.procedural.params["style"]) == 2 for m in models)
    mean_extent = np.mean([procedural.mesh(m).extent for m in models], axis=0)
    assert np.allclose(sprayer.extent, mean_extent, rtol=0.15, atol=0.004), (sprayer.extent, mean_extent)
    assert build_variant_templates(coarse, categories=["can"]) == ({}, {})
    with pytest.raises(ClutterShapeError, match="no procedural training model"):
        build_variant_templates(TemplateConfig(variants=(TemplateVariant("bottle", "odd", "style", 7.0),)))


TURN_Z_SIGNS = np.array([-1.0, -1.0, 1.0], dtype=np.float32)


def test_the_half_turns_a_template_may_take_are_those_its_group_forgives():
    assert half_turns_of("bottle", np.array([0.1, 0.07, 0.2])) == [(), (0, 1)]  # axial: about z only
    assert half_turns_of("mug", np.array([0.12, 0.09, 0.08])) == [()]  # the handle fixes x
    assert half_turns_of("banana", np.array([0.2, 0.07, 0.04])) == [(), (0, 2)]  # end for end
    assert len(half_turns_of("can", np.array([0.07, 0.07, 0.1]))) == 4  # axial_flip: all three
    templates = load_templates()
    sprayer, can = distinct_turns(templates["bottle.sprayer"]), distinct_turns(templates["can"])
    assert np.array_equal(sprayer, [[1, 1, 1], [-1, -1, 1]])  # the head is on one side
    assert np.array_equal(can, [[1, 1, 1]])  # a can looks the same turned any way


def test_fields_turned_to_agree_before_they_are_averaged():
    """Two copies of an L-shaped solid, one turned half about z: averaged as they come they
    blur into a symmetric cross, turned to agree they keep the L."""
    field = np.ones((6, 6, 4))
    field[1:3, 1:5, 1:3] = -1.0  # the long arm along y, off centre in x
    field[1:5, 1:2, 1:3] = -1.0  # the short arm along x
    turned = np.flip(field, axis=(0, 1))
    aligned = aligned_by_group([field, turned], np.ones(2), [(), (0, 1)])
    assert np.array_equal(np.mean(aligned, axis=0), field)
    assert not np.array_equal(np.mean([field, turned], axis=0), field)
    assert aligned_by_group([field, turned], np.ones(2), [()])[1] is turned  # none forgiven: as they come


def test_the_estimator_turns_the_sprayer_template_with_the_object():
    """A held-out spray bottle's points and the same points turned half about z: the estimator
    keeps the sprayer template both times, turned the other way the second time, and a can's
    template is never turned."""
    from clutter_shape.objects.procedural import generate, sample_parameters
    from clutter_shape.shape.estimate import ShapeEstimator
    from clutter_shape.shape.pose import Segment

    rng = np.random.default_rng(4)
    while round((params := sample_parameters("bottle", rng, held_out=True))["style"]) != 2:
        pass
    mesh = generate("bottle", params, 0)
    points = trimesh.sample.sample_surface(trimesh.Trimesh(mesh.vertices, mesh.faces), 3000, seed=1)[0]
    seen = points[points[:, 1] < 0.01]  # one side, head included
    can = generate("can", sample_parameters("can", rng, held_out=True), 1)
    can_points = trimesh.sample.sample_surface(trimesh.Trimesh(can.vertices, can.faces), 3000, seed=1)[0]
    estimator = ShapeEstimator()
    clouds = [seen, seen * TURN_Z_SIGNS, can_points[can_points[:, 1] < 0]]
    segments = [Segment(i, c, 1.0, p) for i, (c, p) in enumerate(zip(("bottle", "bottle", "can"), clouds, strict=True))]
    _, _, keys, turns = estimator.parameters(segments, clouds)
    assert keys[:2] == ["bottle.sprayer", "bottle.sprayer"] and keys[2] == "can"
    assert np.array_equal(turns[0] * TURN_Z_SIGNS, turns[1]) and np.array_equal(turns[2], [1, 1, 1])
