"""The point method end to end on real scenes: segment, evaluate, train, resume."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from clutter_shape.cli.main import main
from clutter_shape.dataset import layout
from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.files import save_png
from clutter_shape.dataset.predictions import Segmentation, load_segmentation, save_segmentation
from clutter_shape.dataset.reader import load_scene
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id
from clutter_shape.segmentation.config import (
    GroupingConfig,
    GroupingTuningConfig,
    PointNetConfig,
    PointSegConfig,
    RefineConfig,
    TrainConfig,
)
from clutter_shape.segmentation.model_io import load_model, save_model
from clutter_shape.segmentation.pointnet import PointSegNet
from clutter_shape.segmentation.train import _add_scales, train_point_segmentation
from clutter_shape.sim.generate import generate_split

SMALL = PointSegConfig(
    network=PointNetConfig(channels=(16, 32, 48, 64), embedding=16), refine=RefineConfig(width=32, epochs=2)
)


@pytest.fixture(scope="module")
def untrained_model(tmp_path_factory):
    """A real network with initial weights: enough to exercise every code path."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "untrained.pt"
    save_model(path, PointSegNet(SMALL.network, len(CATEGORY_NAMES)), SMALL, {"note": "untrained"})
    return path


def test_segment_writes_the_spec_file(capsys, ten_object_scene, untrained_model, tmp_path):
    out = tmp_path / "pred"
    assert (
        main(
            ["segment", str(ten_object_scene), "--method", "point", "--out", str(out), "--model", str(untrained_model)]
        )
        == 0
    )
    segmentation = load_segmentation(out)
    cloud = fuse_scene(load_scene(ten_object_scene), with_labels=True)
    assert np.array_equal(segmentation.points, cloud.points)
    m = len(segmentation.instance_category)
    assert segmentation.instance.min() >= -1 and segmentation.instance.max() < max(m, 1)
    assert np.all((segmentation.instance_score >= 0) & (segmentation.instance_score <= 1))
    inside = segmentation.instance >= 0
    assert np.all(segmentation.category[~inside] == -1)
    assert np.array_equal(segmentation.category[inside], segmentation.instance_category[segmentation.instance[inside]])


def table_only_scene(source, target):
    """A copy of a scene whose depth shows the bare table (no objects at all)."""
    shutil.copytree(source, target)
    scene = load_scene(target)
    for view in scene.views:
        rays = view.camera.pixel_rays().reshape(-1, 3) @ view.camera.R_w2c  # world directions (z = 1 in camera)
        origin = view.camera.position
        t = -origin[2] / rays[:, 2]  # ray parameter to reach z = 0
        depth = np.where(t > 0, t, 0.0).reshape(view.camera.height, view.camera.width)
        save_png(layout.depth_path(target, view.view_id), np.rint(depth * 1e4).astype(np.uint16))
    return target


def test_a_scene_without_objects_gives_zero_instances(ten_object_scene, untrained_model, tmp_path):
    empty = table_only_scene(ten_object_scene, tmp_path / "000000")
    assert len(fuse_scene(load_scene(empty), with_labels=False)) < 50
    out = tmp_path / "pred"
    assert main(["segment", str(empty), "--method", "point", "--out", str(out), "--model", str(untrained_model)]) == 0
    assert len(load_segmentation(out).instance_category) == 0


def test_missing_or_corrupt_model_is_a_one_line_error(capsys, ten_object_scene, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model")
    for model, fragment in ((bad, "cannot read model file"), (tmp_path / "none.pt", "model file not found")):
        code = main(
            ["segment", str(ten_object_scene), "--method", "point", "--out", str(tmp_path / "p"), "--model", str(model)]
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and fragment in err[0]
    assert not (tmp_path / "p").exists()


def ground_truth_prediction(scene_dir, pred_dir, shuffle_scores=False):
    scene = load_scene(scene_dir)
    cloud = fuse_scene(scene, with_labels=True)
    ids = sorted({o.inst_id for o in scene.objects})
    categories = np.array([category_id(o.category) for o in sorted(scene.objects, key=lambda o: o.inst_id)])
    save_segmentation(
        pred_dir,
        Segmentation(
            points=cloud.points,
            instance=cloud.labels,
            category=np.where(cloud.labels >= 0, categories[np.maximum(cloud.labels, 0)], -1),
            instance_category=categories,
            instance_score=np.linspace(1.0, 0.5, len(ids)),
        ),
    )


def test_evaluate_scores_the_ground_truth_at_100(capsys, ten_object_dataset, tmp_path):
    split = ten_object_dataset / "test"
    for scene in sorted(split.iterdir()):
        ground_truth_prediction(scene, tmp_path / "oracle" / "test" / scene.name)
    report = tmp_path / "report.json"
    code = main(["evaluate", str(split), "--pred", str(tmp_path / "oracle"), "--json", str(report), "--quiet"])
    out = capsys.readouterr().out
    assert code == 0
    assert "| oracle | 100.00 | 100.00 | 100.00 |" in out
    figures = json.loads(report.read_text())["segmentation"]["oracle"]["test"]
    assert figures["mAP"] == 1.0 and figures["column"] == "Normal"


def test_evaluate_needs_every_prediction(capsys, ten_object_dataset, tmp_path):
    (tmp_path / "empty").mkdir()
    code = main(["evaluate", str(ten_object_dataset / "test"), "--pred", str(tmp_path / "empty"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no prediction" in err[0]


def test_training_runs_validates_and_resumes(tiny_dataset, tmp_path):
    # Eager steps: compiling costs this tiny network more than it saves (the compiled
    # steps are tested in tests/test_training_engine.py).
    config = TrainConfig(epochs=2, scenes_per_step=1, max_train_scenes=2, val_scenes=1, compile=False)
    grid = GroupingTuningConfig(link_radii=(0.005, 0.007), shift_tolerances=(0.01, 0.02), min_points=(30,))
    first = train_point_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False, tuning=grid)
    assert [h["epoch"] for h in first["history"]] == [1, 2]
    assert config.validate_every > 2 and "mAP" not in first["history"][0]  # only the last epoch validates
    assert 0.0 <= first["history"][1]["mAP"] <= 1.0
    assert first["history"][1]["total"] < first["history"][0]["total"] + 1.0
    assert (tmp_path / "a.pt.checkpoint").is_file()
    model = load_model(tmp_path / "a.pt")
    network = model.network
    assert model.config.network == SMALL.network and model.config.refine == SMALL.refine
    assert model.training["train_scenes"] == 2 and model.refiner is not None
    # The grouping is the best of the grid on the validation scene, and ships in the model.
    # Then other scales of the grid are tried with it, then the semantic weight, then the
    # refiner's views.
    tried = model.training["grouping_tuning"]
    rank = lambda r: (r["mAP"], r["AP50"])  # noqa: E731
    grouping_rows = [r for r in tried.values() if "semantic_weight" not in r and "more_scales" not in r]
    scale_rows = [r for r in tried.values() if "semantic_weight" not in r and "more_scales" in r]
    weight_rows = [r for r in tried.values() if "semantic_weight" in r and "refiner_views" not in r]
    view_rows = [r for r in tried.values() if "refiner_views" in r]
    assert len(grouping_rows) == 4 and [r["semantic_weight"] for r in weight_rows] == [0.0, 0.25, 0.5]
    best = max(grouping_rows, key=rank)
    chosen = model.config.grouping
    assert all(
        (r["link_radius"], r["shift_tolerance"], r["min_points"])
        == (chosen.link_radius, chosen.shift_tolerance, chosen.min_points)
        == (best["link_radius"], best["shift_tolerance"], best["min_points"])
        for r in weight_rows + scale_rows
    )
    # The first round tries each of the three other (link, shift) pairs as a second scale;
    # the best union is kept only when it beats the single setting by the minimum gain.
    pairs = {(link, shift) for link in (0.005, 0.007) for shift in (0.01, 0.02)}
    first_round = [r for r in scale_rows if len(r["more_scales"]) == 1]
    assert {tuple(r["more_scales"][0]) for r in first_round} == pairs - {(chosen.link_radius, chosen.shift_tolerance)}
    winner = max(first_round, key=rank)
    gained = winner["mAP"] >= best["mAP"] + grid.min_scale_gain
    assert (chosen.more_scales[:1] == (tuple(winner["more_scales"][0]),)) if gained else chosen.more_scales == ()
    assert all(tuple(map(tuple, r.get("more_scales", ()))) == chosen.more_scales for r in weight_rows)
    weighed = max(weight_rows, key=rank)
    assert chosen.semantic_weight == weighed["semantic_weight"]
    assert [r["refiner_views"] for r in view_rows] == list(grid.refiner_views)
    assert all(r["semantic_weight"] == chosen.semantic_weight for r in view_rows)
    viewed = max(view_rows, key=rank)
    assert chosen.refiner_views == viewed["refiner_views"]
    assert model.training["final_val"]["mAP"] == viewed["mAP"]
    # The same seed reproduces the weights; a rerun resumes from the last checkpoint.
    second = train_point_segmentation(tiny_dataset, tmp_path / "b.pt", config, SMALL, progress=False, tuning=grid)
    again = load_model(tmp_path / "b.pt").network
    for (name, a), (_, b) in zip(network.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-5), name
    assert second["history"] == first["history"]
    # Compiled or eager steps are not part of what a checkpoint must match.
    compiled = replace(config, compile=True)
    resumed = train_point_segmentation(tiny_dataset, tmp_path / "a.pt", compiled, SMALL, progress=False, tuning=grid)
    assert resumed["history"] == first["history"]  # nothing left to train
    # Tuning on a second validation set (here the same scenes) re-tunes a finished run.
    twice = train_point_segmentation(
        tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False, tuning=grid, tune_also=[tiny_dataset]
    )
    assert twice["history"] == first["history"]
    assert all(
        len(r["mAP_per_set"]) == 2 and r["mAP_per_set"][0] == r["mAP_per_set"][1]
        for r in twice["grouping_tuning"].values()
    )
    # More objects for the refiner (one more scene) retrain the refiner alone.
    refiner_before = load_model(tmp_path / "a.pt").refiner.state_dict()
    extra = tmp_path / "more"
    generate_split(extra, "train", scenes=1, objects=(5, 5), seed=24, progress=False)
    more = train_point_segmentation(
        tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False, tuning=grid, refine_also=[extra]
    )
    assert more["history"] == first["history"] and more["refine_also"] == [{"dataset": str(extra), "scenes": 1}]
    assert first["refine_also"] == []
    refiner_after = load_model(tmp_path / "a.pt").refiner.state_dict()
    assert any(not torch.allclose(refiner_before[k].float(), refiner_after[k].float()) for k in refiner_before)


def test_refine_also_is_checked(capsys, tiny_dataset, tmp_path):
    out = tmp_path / "c.pt"
    args = ["train", "segmentation", str(tiny_dataset), "--out", str(out), "--refine-also"]
    for extra, message in (
        ([str(tmp_path / "missing")], "--refine-also: dataset folder not found"),
        ([str(tiny_dataset), "--method", "rgb"], "--method point only"),
    ):
        code = main([*args, *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0] and not out.exists()
    empty = tmp_path / "empty"
    (empty / "train").mkdir(parents=True)
    for other, message in ((empty, "no scenes"), (tiny_dataset, "is the training dataset")):
        code = main([*args, str(other), "--epochs", "1"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0] and not out.exists()


def test_the_shipped_model_loads_and_segments(ten_object_scene):
    """The model `segment --method point` uses by default: backbone and refiner, trained
    by `train segmentation` (README), finds the objects of a fresh 10-object scene."""
    from clutter_shape.evaluation.segmentation_ap import SceneInstances, segmentation_ap
    from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL
    from clutter_shape.segmentation.predict import PointSegmenter

    model = load_model(SHIPPED_POINT_MODEL)
    assert model.refiner is not None and model.training["train_scenes"] >= 100
    assert SHIPPED_POINT_MODEL.stat().st_size < 5e6
    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=True)
    found = PointSegmenter().segment(cloud)
    result = segmentation_ap(
        [
            SceneInstances(
                cloud.labels,
                {o.inst_id: category_id(o.category) for o in scene.objects},
                found.instance,
                found.instance_category,
                found.instance_score,
            )
        ],
        CATEGORY_NAMES,
    )
    assert result.AP25 > 0.3  # a working model; the real figures come from `evaluate`


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("instance_score", lambda s: np.full_like(s, np.nan), "instance_score must lie in 0..1"),
        ("instance_category", lambda c: c + 100, "instance_category must lie in"),
        ("instance_category", lambda c: c.reshape(1, -1), "must be 1-D"),
        ("instance", lambda i: i.astype(np.float32), "must hold integers"),
        ("points", lambda p: p.reshape(-1), "points must be (n, 3)"),
    ],
)
def test_evaluate_rejects_malformed_predictions(capsys, ten_object_dataset, tmp_path, field, value, fragment):
    split = ten_object_dataset / "test"
    scene = sorted(split.iterdir())[0]
    pred = tmp_path / "bad" / scene.name
    ground_truth_prediction(scene, pred)
    data = dict(np.load(pred / "segmentation.npz"))
    data[field] = value(data[field])
    np.savez(pred / "segmentation.npz", **data)
    code = main(["evaluate", str(split), "--pred", str(tmp_path / "bad"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err


def test_evaluate_keeps_splits_of_one_clutter_level_apart(capsys, ten_object_dataset, tmp_path):
    copy = tmp_path / "data"
    shutil.copytree(ten_object_dataset, copy)
    shutil.copytree(copy / "test", copy / "test_again")
    manifest = json.loads((copy / "dataset.json").read_text())
    manifest["splits"]["test_again"] = manifest["splits"]["test"]
    (copy / "dataset.json").write_text(json.dumps(manifest))
    for split in ("test", "test_again"):
        for scene in sorted((copy / split).iterdir()):
            ground_truth_prediction(scene, tmp_path / "oracle" / split / scene.name)
    assert (
        main(["evaluate", str(copy / "test"), str(copy / "test_again"), "--pred", str(tmp_path / "oracle"), "--quiet"])
        == 0
    )
    out = capsys.readouterr().out
    assert "test mAP" in out and "test_again mAP" in out


def test_unknown_device_is_a_one_line_error(capsys, ten_object_scene, untrained_model, tmp_path):
    args = ["segment", str(ten_object_scene), "--method", "point", "--out", str(tmp_path / "p")]
    code = main([*args, "--model", str(untrained_model), "--device", "gpu"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--device" in err[0]


def test_refiner_proposals_are_stretched_within_the_range():
    from clutter_shape.segmentation.refine import _stretch

    rng = np.random.default_rng(0)
    features = np.tile(np.array([[1.0, 1.0, 1.0, 0.5]], np.float32), (4, 1))
    assert _stretch(features, rng, (1.0, 1.0)) is features
    drawn = np.stack([_stretch(features, rng, (0.8, 1.25))[0] for _ in range(400)])
    assert np.all((drawn[:, :3] >= 0.8 - 1e-6) & (drawn[:, :3] <= 1.25 + 1e-6))
    assert np.allclose(drawn[:, 3], 0.5 * drawn[:, 2])  # the height stretches with z
    same = np.isclose(drawn[:, 0], drawn[:, 1])
    assert 0.4 < same.mean() < 0.6  # x and y alike half the time, else independent
    assert np.log(drawn[:, 2]).std() > 0.1 and abs(np.log(drawn[:, 2]).mean()) < 0.03


def test_the_refiner_trains_the_same_with_its_batches_drawn_ahead(tiny_dataset, monkeypatch):
    """The refiner draws its next batch in a thread while one trains; one thread draws them
    in order, so the weights are those of a plain loop, bit for bit."""
    from clutter_shape.dataset.cloud import load_samples
    from clutter_shape.dataset.reader import scene_dirs
    from clutter_shape.segmentation import refine
    from clutter_shape.training.engine import deterministic

    examples = refine.ProposalExamples(load_samples(scene_dirs(tiny_dataset / "train")[:2]), 30, (0.8, 1.25))
    config = RefineConfig(width=16, epochs=2, batch=3, points=64)

    def trained() -> list[torch.Tensor]:
        with deterministic():
            return list(refine.train_refiner(examples, len(CATEGORY_NAMES), config, "cpu").state_dict().values())

    ahead = trained()
    monkeypatch.setattr(refine, "prefetched", lambda make, items: map(make, items))
    plain = trained()
    assert len(examples) > 2 * config.batch
    assert all(torch.equal(a, b) for a, b in zip(ahead, plain, strict=True))


def test_a_stretched_training_scene_keeps_its_offsets_pointing_at_the_centres(tiny_dataset):
    from clutter_shape.dataset.cloud import load_samples
    from clutter_shape.dataset.reader import scene_dirs
    from clutter_shape.segmentation.train import _batch, _Prepared

    item = _Prepared(load_samples(scene_dirs(tiny_dataset / "train")[:1])[0], SMALL)
    plain = _batch([item], None)
    features, hierarchy, semantic, offsets = _batch([item], np.random.default_rng(3), (0.8, 1.25))
    points = hierarchy.points[0].astype(np.float64)
    assert np.array_equal(semantic, plain[2]) and not np.allclose(points, plain[1].points[0])
    instance = item.sample.instance
    for i in np.unique(instance[instance >= 0]):
        own = instance == i
        assert np.allclose(points[own] + offsets[own], points[own].mean(axis=0), atol=1e-5)
    above = plain[1].points[0][:, 2] > 0.005
    height = points[above, 2] / plain[1].points[0][above, 2]  # z stretches about the table
    assert np.allclose(height, height[0], rtol=1e-4) and 0.8 - 1e-4 < height[0] < 1.25 + 1e-4
    assert np.allclose(features[above, 2] / points[above, 2], features[above, 2][0] / points[above, 2][0], rtol=1e-4)


@pytest.mark.parametrize(("cin", "cout", "n"), [(5, 7, 60), (7, 7, 4)])  # 4 points: repeated neighbours
def test_the_kNN_block_is_the_linear_map_of_the_concatenated_edge(cin, cout, n):
    """While training, the block projects features before gathering them and pools with
    ``max``: it must compute what the textbook form (gather, concatenate, linear, ``amax``)
    computes, values and gradients, and so must its inference path, so weights trained
    either way are the same model."""
    from clutter_shape.segmentation.hierarchy import knn_graph
    from clutter_shape.segmentation.pointnet import LocalAggregation

    torch.manual_seed(0)
    block = LocalAggregation(cin, cout).double().train()
    points = torch.rand(n, 3, dtype=torch.float64)
    neighbours = torch.from_numpy(knn_graph(points.numpy(), 6))
    features = torch.randn(n, cin, dtype=torch.float64, requires_grad=True)

    def textbook(features):
        n, k = neighbours.shape
        relative = (points[neighbours] - points[:, None, :]) / 0.1
        edges = block.edge(torch.cat([features[neighbours], relative], dim=-1))
        edges = torch.relu(block.edge_norm(edges.reshape(n * k, -1))).reshape(n, k, -1)
        return torch.relu(block.out_norm(block.out(edges.amax(dim=1))) + block.skip(features))

    results = []
    for forward in (lambda f: block(f, points, neighbours, 0.1), textbook):
        block.zero_grad()
        out = forward(features)
        grads = torch.autograd.grad((out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum(),
                                    [features, *block.parameters()])  # fmt: skip
        results.append((out, grads))
    (out, grads), (expected, expected_grads) = results
    assert torch.allclose(out, expected, atol=1e-12)
    assert all(torch.allclose(g, e, atol=1e-10) for g, e in zip(grads, expected_grads, strict=True))
    with torch.no_grad():  # inference takes the other path
        assert torch.allclose(block(features, points, neighbours, 0.1), expected, atol=1e-12)


def test_blended_categories_weigh_refiner_against_backbone():
    from clutter_shape.segmentation.predict import blend_categories

    refined = np.array([[0.8, 0.2, 0.0], [0.2, 0.7, 0.1]])
    semantic = np.array([[0.1, 0.9, 0.0], [0.3, 0.3, 0.4]])
    assert blend_categories(refined, semantic, 0.0) is refined
    assert np.allclose(blend_categories(refined, semantic, 1.0), semantic, atol=1e-5)
    half = blend_categories(refined, semantic, 0.5)
    assert np.allclose(half.sum(axis=1), 1.0)
    # The geometric mean: sqrt(.8 * .1) < sqrt(.2 * .9), so the backbone's confidence turns the first.
    assert list(half.argmax(axis=1)) == [1, 1]
    assert list(blend_categories(refined, semantic, 0.25).argmax(axis=1)) == [0, 1]


def test_model_files_from_before_the_blend_keep_the_refiner_alone():
    data = PointSegConfig().to_json()
    assert PointSegConfig.from_json(data).grouping.semantic_weight == GroupingConfig().semantic_weight
    del data["grouping"]["semantic_weight"]
    assert PointSegConfig.from_json(data).grouping.semantic_weight == 0.0


def test_model_files_from_before_the_refiner_views_score_one_view():
    data = PointSegConfig().to_json()
    del data["grouping"]["refiner_views"]
    assert PointSegConfig.from_json(data).grouping.refiner_views == 1


def test_model_files_from_before_local_geometry_keep_coordinates_alone():
    data = PointSegConfig().to_json()
    assert PointSegConfig.from_json(data).refine.local_geometry == RefineConfig().local_geometry > 0
    del data["refine"]["local_geometry"]
    assert PointSegConfig.from_json(data).refine.local_geometry == 0


def test_local_geometry_finds_planes_spheres_and_lines():
    from clutter_shape.segmentation.refine import local_geometry

    generator = torch.Generator().manual_seed(0)
    flat = torch.cat([torch.rand(3, 256, 2, generator=generator), torch.zeros(3, 256, 1)], dim=2)
    plane = local_geometry(flat, 16)
    assert plane.shape == (3, 256, 5)
    assert torch.allclose(plane[..., 2].abs(), torch.ones(3, 256)) and plane[..., 3].max() < 1e-4
    sphere = torch.randn(5, 256, 3, generator=generator)
    sphere = sphere / sphere.norm(dim=2, keepdim=True) + torch.tensor([0.3, -0.2, 0.5])
    round_ = local_geometry(sphere, 16)
    outward = sphere - sphere.mean(dim=1, keepdim=True)
    cosine = (round_[..., :3] * outward).sum(dim=2) / outward.norm(dim=2)
    assert cosine.min() > 0.8 and round_[..., 3].mean() > 10 * plane[..., 3].mean()
    line = torch.linspace(0, 1, 256)[None, :, None] * torch.tensor([1.0, 2.0, 0.5]) + 1e-3 * torch.rand(
        1, 256, 3, generator=generator
    )
    assert local_geometry(line, 16)[..., 4].mean() > 0.9 > plane[..., 4].mean()
    # Taken in chunks, the answer is the same.
    assert torch.allclose(local_geometry(sphere, 16, chunk=2), round_, atol=1e-6)


def test_the_refiners_inputs_computed_ahead_give_the_same_answer():
    """Training computes the local geometry in the thread that draws the next batch
    (``ProposalNet.inputs``); ``forward`` then takes the complete inputs as they are."""
    from clutter_shape.segmentation.refine import ProposalNet, local_geometry

    torch.manual_seed(0)
    network = ProposalNet(11, 32, local_geometry=16).eval()
    features = torch.randn(4, 64, 4, generator=torch.Generator().manual_seed(1))
    ahead = network.inputs(features)
    assert torch.equal(ahead, torch.cat([features, local_geometry(features[:, :, :3], 16)], dim=2))
    assert torch.equal(network.inputs(ahead), ahead)  # complete inputs are not extended again
    first = network.points[0]  # the first layer sees the 9 channels either way
    assert first.in_channels == ahead.shape[2] == 9
    for raw, computed in zip(network(features), network(ahead), strict=True):
        assert torch.equal(raw, computed)
    plain = ProposalNet(11, 32).eval()
    assert plain.inputs(features) is features


def test_a_refiner_with_local_geometry_scores_proposals():
    from clutter_shape.segmentation.refine import ProposalNet, score_proposals

    torch.manual_seed(0)
    plain, shaped = ProposalNet(11, 32).eval(), ProposalNet(11, 32, local_geometry=16).eval()
    assert plain.points[0].in_channels == 4 and shaped.points[0].in_channels == 9
    points = np.random.default_rng(1).normal(scale=0.03, size=(300, 3))
    probabilities, iou = score_proposals(shaped, points, [np.arange(0, 200), np.arange(100, 300)], 64, "cpu")
    assert probabilities.shape == (2, 11) and np.allclose(probabilities.sum(axis=1), 1.0, atol=1e-5)
    assert iou.shape == (2,) and np.all((iou >= 0) & (iou <= 1))


def test_refiner_views_average_turned_samples_and_one_view_is_unchanged():
    from clutter_shape.segmentation.refine import ProposalNet, score_proposals, view_transform

    torch.manual_seed(0)
    network = ProposalNet(11, 32).eval()
    rng = np.random.default_rng(3)
    points = rng.normal(scale=0.03, size=(400, 3)) + np.array([0.1, 0.0, 0.05])
    proposals = [np.arange(0, 200), np.arange(150, 400), np.arange(10, 60)]
    one = score_proposals(network, points, proposals, 64, "cpu")
    first = score_proposals(network, points, proposals, 64, "cpu", views=1)
    assert all(np.array_equal(a, b) for a, b in zip(one, first, strict=True))
    eight_probabilities, eight_iou = score_proposals(network, points, proposals, 64, "cpu", views=8)
    assert eight_probabilities.shape == (3, 11) and eight_iou.shape == (3,)
    assert np.allclose(eight_probabilities.sum(axis=1), 1.0, atol=1e-5)
    assert not np.allclose(eight_probabilities, one[0])
    # The views are rigid turns (and mirrors) about z: they keep lengths and the height.
    for view in range(8):
        turn = view_transform(view, 8)
        assert np.allclose(turn @ turn.T, np.eye(3)) and np.allclose(turn[2], [0, 0, 1])
    assert np.array_equal(view_transform(0, 8), np.eye(3))
    assert np.linalg.det(view_transform(1, 8)) < 0 < np.linalg.det(view_transform(2, 8))


def test_more_scales_survive_the_model_file_and_older_files_have_none():
    from dataclasses import replace

    config = PointSegConfig()
    config = replace(config, grouping=replace(config.grouping, more_scales=((0.004, 0.01), (0.004, 0.015))))
    data = json.loads(json.dumps(config.to_json()))  # as stored: lists
    assert PointSegConfig.from_json(data) == config
    del data["grouping"]["more_scales"]
    assert PointSegConfig.from_json(data).grouping.more_scales == ()


def test_the_semantic_weight_renames_and_rescores_proposals(ten_object_scene):
    from clutter_shape.segmentation.predict import PointSegmenter

    cloud = fuse_scene(load_scene(ten_object_scene), with_labels=True)
    shipped = PointSegmenter()
    alone, backbone = (shipped.with_grouping(semantic_weight=w) for w in (0.0, 1.0))
    assert shipped.config.grouping.semantic_weight == load_model(shipped.model_path).config.grouping.semantic_weight
    assert alone.network is shipped.network and alone.config.grouping.semantic_weight == 0.0
    one, other = alone.segment(cloud), backbone.segment(cloud)
    assert len(one.instance_score) and len(other.instance_score)
    assert not np.array_equal(one.instance_score, other.instance_score)


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--method", "rgb", "--semantic-weight", "0.5"], "belongs to --method point"),
        (["--method", "point", "--semantic-weight", "1.5"], "must lie in 0..1"),
        (["--method", "rgb", "--scales", "5/10"], "belongs to --method point"),
        (["--method", "rgb", "--refiner-views", "8"], "belongs to --method point"),
        (["--method", "point", "--refiner-views", "0"], "must lie in 1..64"),
        (["--method", "point", "--scales", "5"], "LINK/SHIFT pairs"),
        (["--method", "point", "--scales", "5/x,4/20"], "LINK/SHIFT pairs"),
        (["--method", "point", "--scales", "5/0"], "LINK/SHIFT pairs"),
        (["--method", "point", "--scales", "5/nan"], "LINK/SHIFT pairs"),
        (["--method", "point", "--scales", "5/10,5/10"], "names a pair twice"),
    ],
)
def test_impossible_point_options_are_one_line_errors(capsys, ten_object_scene, tmp_path, extra, fragment):
    code = main(["segment", str(ten_object_scene), "--out", str(tmp_path / "p"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0]
    assert not (tmp_path / "p").exists()


def test_scales_override_the_models_grouping(ten_object_scene, tmp_path):
    from clutter_shape.segmentation.predict import PointSegmenter

    code = main(["segment", str(ten_object_scene), "--method", "point", "--scales", "5/7.5", "--out", str(tmp_path)])
    assert code == 0
    single = PointSegmenter().with_grouping(link_radius=0.005, shift_tolerance=0.0075, more_scales=())
    expected = single.segment(fuse_scene(load_scene(ten_object_scene), with_labels=False))
    written = load_segmentation(tmp_path)
    assert np.array_equal(written.instance, expected.instance)
    assert np.allclose(written.instance_score, expected.instance_score)


def test_scales_are_added_greedily_while_they_gain():
    """A fake scorer: 5/10 alone 0.40; with 5/7.5 0.43, with 4/20 0.45, with both 0.46; then no
    candidate is left. Candidates are the best singles, tried in the order of their scores."""
    grid = GroupingTuningConfig(max_scales=4, scale_candidates=2, min_scale_gain=0.002)
    single = lambda link, shift, m: ((m, m), {"link_radius": link, "shift_tolerance": shift, "min_points": 60})  # noqa: E731
    pairs = ((0.005, 0.01, 0.4), (0.004, 0.02, 0.3), (0.005, 0.0075, 0.35), (0.006, 0.01, 0.1))
    singles = [single(*pair) for pair in pairs]
    gains = {(0.004, 0.02): 0.05, (0.005, 0.0075): 0.03, (0.006, 0.01): 0.5}
    tried = []

    def score(settings: dict):
        extras = settings["more_scales"]
        tried.append(extras)
        value = 0.40 + sum(gains[e] for e in extras) - (0.02 if len(extras) == 2 else 0.0)
        return (value, value), settings

    best = _add_scales(singles[0], singles, grid, score)
    # 6/10 is not among the 2 best candidates, so its large gain is never seen.
    assert tried == [((0.005, 0.0075),), ((0.004, 0.02),), ((0.004, 0.02), (0.005, 0.0075))]
    assert best[1]["more_scales"] == ((0.004, 0.02), (0.005, 0.0075))
    stop = GroupingTuningConfig(max_scales=4, scale_candidates=2, min_scale_gain=0.2)
    assert _add_scales(singles[0], singles, stop, score) is singles[0]


def test_the_tuning_cache_groups_and_scores_as_the_grouping_and_the_refiner_do(tiny_dataset, ten_object_scene):
    """The tuning groups each (link, shift) once at the smallest minimum size and filters,
    and scores each scale's proposals once: for single and multi-scale settings, a larger
    minimum and another number of refiner views, in two sets of unequal length, each
    scene's proposals are those ``grouping.proposals`` gives, in the same order, and the
    refiner's answers those of scoring that list from scratch."""
    from dataclasses import replace

    from clutter_shape.dataset.cloud import load_sample
    from clutter_shape.segmentation.grouping import proposals
    from clutter_shape.segmentation.predict import PointSegmenter
    from clutter_shape.segmentation.refine import score_proposals
    from clutter_shape.segmentation.train import _Prepared, _ProposalCache

    shipped = PointSegmenter()
    paths = (tiny_dataset / "val" / "000000", ten_object_scene)
    items = [_Prepared(load_sample(path), shipped.config) for path in paths]
    outputs = [shipped.outputs(item.sample.points, item.sample.colors) for item in items]
    sets, set_outputs = [items, items[1:]], [outputs, outputs[1:]]
    base = replace(shipped.config, grouping=replace(shipped.config.grouping, more_scales=()))
    cache = _ProposalCache(sets, set_outputs, base, smallest=30, refiner=shipped.refiner)
    other_views = 1 if base.grouping.refiner_views != 1 else 8
    settings = [
        {"link_radius": 0.005, "shift_tolerance": 0.0075, "min_points": 30},
        {"link_radius": 0.005, "shift_tolerance": 0.0075, "min_points": 100},
        {"link_radius": 0.005, "shift_tolerance": 0.0075, "min_points": 60, "more_scales": ((0.004, 0.015),)},
        {"link_radius": 0.005, "shift_tolerance": 0.0075, "min_points": 60, "refiner_views": other_views},
    ]
    for chosen in settings:
        grouping = replace(base.grouping, **chosen)  # a setting without views scores the config's
        grouped = cache.grouped(chosen)
        assert [len(scenes) for scenes in grouped] == [2, 1]
        for scenes, items_of_set, outs in zip(grouped, sets, set_outputs, strict=True):
            for (cached, (refined, iou)), item, out in zip(scenes, items_of_set, outs, strict=True):
                points = item.sample.points
                expected = proposals(points, out.offsets, out.probabilities, grouping)
                assert len(cached) == len(expected) == len(refined) == len(iou) > 0
                for (score, category, members), (s, c, m) in zip(cached, expected, strict=True):
                    assert (score, category) == (s, c) and np.array_equal(members, m)
                members = [m for _, _, m in expected]
                scratch = score_proposals(
                    shipped.refiner, points, members, base.refine.points, "cpu", grouping.refiner_views
                )
                assert np.allclose(refined, scratch[0], atol=1e-5) and np.allclose(iou, scratch[1], atol=1e-5)
    cache.keep([(0.004, 0.015)])
    assert list(cache.scales) == [(0.004, 0.015)] and {pair for pair, _ in cache.answers} == {(0.004, 0.015)}
    with pytest.raises(ValueError, match="below"):
        cache.grouped({**settings[0], "min_points": 20})
    without_refiner = _ProposalCache([items], [outputs], base, smallest=30)
    assert without_refiner.grouped(settings[0])[0][0][1] is None  # no refiner, no answers


def test_the_scale_search_asks_only_for_the_contenders_the_cache_kept():
    """Whatever the grid's scores (ties included), every pair ``_add_scales`` scores is
    among ``_contenders``, the pairs the tuning keeps after the grid."""
    from clutter_shape.segmentation.config import GroupingTuningConfig
    from clutter_shape.segmentation.train import _add_scales, _contenders

    grid = GroupingTuningConfig(scale_candidates=3, max_scales=3, min_scale_gain=-1.0)
    pairs = [(link, shift) for link in grid.link_radii for shift in grid.shift_tolerances]
    rng = np.random.default_rng(0)
    for trial in range(20):
        singles = []
        for link, shift in pairs:
            for n in grid.min_points:
                mAP = float(rng.integers(0, 4)) if trial % 2 else float(rng.random())  # ties in odd trials
                singles.append(((mAP, 0.0), {"link_radius": link, "shift_tolerance": shift, "min_points": n}))
        kept = set(_contenders(singles, grid))
        assert len(kept) <= len(grid.min_points) * (grid.scale_candidates + 1)
        asked = []

        def score(settings: dict, asked: list = asked) -> tuple[tuple[float, float], dict]:
            asked.extend(tuple(p) for p in settings["more_scales"])
            return (rng.random(), 0.0), settings

        best = max(singles, key=lambda row: row[0])
        _add_scales(best, singles, grid, score)
        assert asked and set(asked) <= kept and (best[1]["link_radius"], best[1]["shift_tolerance"]) in kept


def test_a_proposals_score_does_not_depend_on_the_others_scored_with_it():
    """Each proposal samples its points from its own seed, so adding, dropping or
    reordering the other proposals leaves its answer as it was (to a batch's rounding)."""
    from clutter_shape.segmentation.refine import ProposalNet, proposal_rng, score_proposals

    torch.manual_seed(0)
    network = ProposalNet(11, 32, local_geometry=16).eval()
    points = np.random.default_rng(4).normal(scale=0.03, size=(500, 3))
    proposals = [np.arange(0, 200), np.arange(150, 400), np.arange(10, 60), np.arange(300, 500)]
    alone = score_proposals(network, points, proposals[1:2], 64, "cpu", views=8)
    together = score_proposals(network, points, proposals[::-1], 64, "cpu", views=8)
    assert np.allclose(alone[0][0], together[0][2], atol=1e-6) and np.allclose(alone[1][0], together[1][2], atol=1e-6)
    first, again = proposal_rng(proposals[0]).random(3), proposal_rng(proposals[0].astype(np.int32)).random(3)
    assert np.array_equal(first, again) and not np.array_equal(first, proposal_rng(proposals[1]).random(3))
