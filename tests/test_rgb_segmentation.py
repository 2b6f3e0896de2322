"""The RGB branch: the Yolact-style network, decoding, projection and merging, the commands."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import IDEAL
from PIL import Image
from scipy import ndimage
from scipy.spatial import cKDTree

from clutter_shape.cli.main import main
from clutter_shape.dataset.predictions import load_segmentation, load_view_masks
from clutter_shape.dataset.reader import load_scene
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import (
    DetectConfig,
    ImageNetConfig,
    ImageTrainConfig,
    MergeConfig,
    NamingConfig,
    RGBSegConfig,
)
from clutter_shape.segmentation.rgb.data import depth_normals, network_input, scene_view_images, smooth_depth
from clutter_shape.segmentation.rgb.detect import detect, fast_nms
from clutter_shape.segmentation.rgb.merge import (
    Partition,
    eroded_labels,
    grow_instances,
    merge_partitions,
    segmentation_from_partitions,
)
from clutter_shape.segmentation.rgb.model_io import load_rgb_model, save_rgb_model
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.targets import box_cropped_mask_loss, build_targets, losses
from clutter_shape.segmentation.rgb.train import (
    EROSIONS,
    THRESHOLDS,
    hue_rotation,
    recolour_instances,
    train_rgb_segmentation,
)
from clutter_shape.sim.generate import generate_split

SMALL = RGBSegConfig(
    network=ImageNetConfig(channels=(8, 8, 16, 16, 16), fpn=16, prototypes=4),
    naming=NamingConfig(widths=(8, 8, 16, 16), hidden=16, epochs=1, views_per_step=4, min_pixels=20),
)


@pytest.fixture(scope="module")
def untrained_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("rgb") / "untrained.pt"
    save_rgb_model(path, ImageInstanceNet(SMALL.network, len(CATEGORY_NAMES)), SMALL, {"note": "untrained"})
    return path


def test_targets_and_losses_on_a_real_view(ten_object_scene):
    views = scene_view_images(ten_object_scene, SMALL.network)
    assert views[0].rgb.shape == (240, 320, 3) and views[0].labels.shape == (240, 320)
    targets = build_targets(views[:2], len(CATEGORY_NAMES), min_pixels=20)
    visible = {int(i) for v in views[:2] for i in np.unique(v.labels[v.labels >= 0])}
    assert 5 <= len(targets.batch) <= 2 * len(visible)
    assert targets.heatmap.max() == 1.0 and int((targets.heatmap == 1.0).sum()) >= len(targets.batch) - 2
    network = ImageInstanceNet(SMALL.network, len(CATEGORY_NAMES))
    optimizer = torch.optim.Adam(network.parameters(), lr=3e-3)
    first = None
    for _ in range(15):
        loss = losses(network(network_input(views[:2], SMALL.network)), targets, 2.0, 0.1)
        optimizer.zero_grad()
        loss["total"].backward()
        optimizer.step()
        first = first if first is not None else float(loss["total"].detach())
    assert float(loss["total"].detach()) < 0.7 * first  # it learns the two views


def test_mask_loss_equals_the_per_instance_cropped_loss(ten_object_scene):
    """The batched mask loss is Yolact's: each instance's mask cropped to its box, the mean
    BCE inside it, averaged over instances (written out here one instance at a time)."""
    views = scene_view_images(ten_object_scene, SMALL.network)[:3]
    targets = build_targets(views, len(CATEGORY_NAMES), min_pixels=20)
    torch.manual_seed(1)
    outputs = ImageInstanceNet(SMALL.network, len(CATEGORY_NAMES))(network_input(views, SMALL.network))
    b, y, x = targets.batch, targets.cell[:, 0], targets.cell[:, 1]
    coefficients = outputs["coefficients"][b, :, y, x]
    terms = []
    for i in range(len(b)):
        y0, y1, x0, x1 = (int(v) for v in targets.crops[i])
        logits = torch.einsum("khw,k->hw", outputs["prototypes"][b[i], :, y0:y1, x0:x1], coefficients[i])
        terms.append(
            torch.nn.functional.binary_cross_entropy_with_logits(logits, targets.masks[i, y0:y1, x0:x1].float())
        )
    expected = torch.stack(terms).mean()
    batched = box_cropped_mask_loss(outputs["prototypes"], coefficients, targets)
    assert len(b) >= 5 and torch.allclose(batched, expected, rtol=1e-5)
    for wrt in (coefficients, outputs["prototypes"]):
        grad_batched = torch.autograd.grad(batched, wrt, retain_graph=True)[0]
        grad_expected = torch.autograd.grad(expected, wrt, retain_graph=True)[0]
        assert torch.allclose(grad_batched, grad_expected, rtol=1e-4, atol=1e-6 * float(grad_expected.abs().max()))


def test_detect_assembles_cropped_masks_and_suppresses_duplicates():
    """Hand-made outputs: one centre peak of category 2 whose coefficients select a prototype
    covering a square; the mask is cut to the predicted box."""
    k, h8, w8 = 2, 30, 40
    prototypes = torch.zeros(1, k, 120, 160)
    prototypes[0, 0, 20:60, 40:80] = 10.0  # a 40x40 square at stride 2 (80x80 input pixels)
    prototypes[0, 0, 20:60, 100:140] = 10.0  # a second blob outside the box: cropped away
    heatmap = torch.full((1, len(CATEGORY_NAMES), h8, w8), -10.0)
    heatmap[0, 2, 10, 15] = 5.0  # centre at input pixel (84, 124)
    heatmap[0, 7, 11, 15] = 1.0  # a rival category's weaker peak a cell away
    box = torch.zeros(1, 4, h8, w8)
    box[0, 0, 10, 15] = box[0, 1, 10, 15] = np.log(10.0)  # 80x80 input pixels
    box[0, 2, 10, 15] = box[0, 3, 10, 15] = 0.0
    coefficients = torch.zeros(1, k, h8, w8)
    coefficients[0, :, 10, 15] = torch.tensor([1.0, 0.0])
    outputs = {"prototypes": prototypes, "heatmap": heatmap, "box": box, "coefficients": coefficients}
    found = detect(outputs, 0, DetectConfig(), (240, 320))
    assert list(found.category) == [2] and found.score[0] > 0.99
    # the heat of every category at the peak: the score on its own, the rival's 3x3 maximum on 7
    assert found.heat.shape == (1, len(CATEGORY_NAMES)) and found.heat[0, 2] == found.score[0]
    assert found.heat[0, 7] == pytest.approx(1 / (1 + np.exp(-1.0)), rel=1e-5)
    assert found.heat[0, 0] == pytest.approx(1 / (1 + np.exp(10.0)), rel=1e-4)
    rows, cols = np.nonzero(found.mask(0))
    assert abs(rows.min() - 40) <= 2 and abs(rows.max() - 119) <= 2
    assert abs(cols.min() - 80) <= 2 and abs(cols.max() - 159) <= 2  # the far blob is cut off
    masks = torch.zeros(3, 10, 10, dtype=torch.bool)
    masks[0, :5], masks[1, :6], masks[2, 5:] = True, True, True
    kept = fast_nms(masks, torch.tensor([1, 1, 1]), torch.tensor([0.9, 0.8, 0.7]), 0.5)
    assert sorted(kept.tolist()) == [0, 2]  # 1 overlaps 0 (IoU 5/6); 2 overlaps nothing


def test_merging_unites_views_of_one_object_only():
    rng = np.random.default_rng(0)
    a = rng.normal([0, 0, 0.05], 0.01, (300, 3))
    b = rng.normal([0.1, 0, 0.05], 0.01, (300, 3))
    points = np.concatenate([a, b])
    ia, ib = np.arange(300), 300 + np.arange(300)
    parts = [
        Partition(ia[:200], 3, [0.9], {0}),  # object a seen by views 0 and 1
        Partition(ia[100:], 3, [0.7], {1}),
        Partition(ib[:200], 3, [0.8], {1}),  # object b in views 1 and 2
        Partition(ib[50:], 3, [0.6], {2}),
        Partition(ib[:150], 5, [0.5], {0}),  # another category never joins
    ]
    merged = merge_partitions(points, parts, threshold=2e-4)
    groups = sorted((p.category, sorted(p.views), len(p.points)) for p in merged)
    assert groups == [(3, [0, 1], 300), (3, [1, 2], 300), (5, [0], 150)]
    assert len(merge_partitions(points, parts, threshold=1e-9)) == 5  # h below every distance
    across = merge_partitions(points, parts, threshold=2e-4, across_categories=True)
    # Now the category-5 mask of view 0 joins b too; b keeps category 3 (scores 0.8 + 0.6 > 0.5).
    assert sorted((p.category, sorted(p.views), len(p.points)) for p in across) == [
        (3, [0, 1], 300),
        (3, [0, 1, 2], 300),
    ]
    segmentation = segmentation_from_partitions(points, merged, num_views=3, config=MergeConfig(grow_radius=0))
    assert len(segmentation.instance_category) == 2  # the category-5 partition lost its points to b
    assert np.all(segmentation.instance >= 0)


def test_merging_skips_only_pairs_that_cannot_unite():
    """The merging measures a pair only when its box bounds stay below h, and stops a
    measurement once one side's mean reaches it: the bounds never exceed the chamfer estimate,
    and a stopped measurement is one that would have reached h anyway."""
    from clutter_shape.geometry.chamfer import chamfer_distance, strided
    from clutter_shape.segmentation.rgb.merge import box_bounds, box_bounds_each

    rng = np.random.default_rng(3)
    sets = [rng.normal(rng.uniform(-0.05, 0.05, 3), 0.01, (int(rng.integers(30, 900)), 3)) for _ in range(12)]
    boxes = np.array([[*s.min(0), *s.max(0)] for s in sets])
    sampled = [strided(s, 64) for s in sets]
    for i, a in enumerate(sets):
        # the trees hold the whole sets, the means run over the strided ones
        estimate = np.array(
            [chamfer_distance(sampled[i], sampled[j], cKDTree(a), cKDTree(b)) for j, b in enumerate(sets)]
        )
        bound = box_bounds(sampled[i], boxes) + box_bounds_each(sampled, boxes[i])
        assert np.all(bound <= estimate + 1e-12)
        for j, b in enumerate(sets):
            h = float(np.median(estimate))
            stopped = chamfer_distance(sampled[i], sampled[j], cKDTree(a), cKDTree(b), stop_at=h)
            assert stopped == estimate[j] or (stopped == np.inf and estimate[j] >= h)
    assert box_bounds(sets[0], boxes[:1]) == 0.0  # a set lies inside its own box


def test_label_erosion_matches_eroding_every_mask():
    rng = np.random.default_rng(1)
    labels = ndimage.zoom(rng.integers(-1, 4, (12, 16)), 5, order=0)  # blocks of 4 masks and background
    structure = ndimage.generate_binary_structure(2, 1)
    for erosion in (1, 2, 3):
        eroded = eroded_labels(labels, erosion)
        for m in range(4):
            expected = ndimage.binary_erosion(labels == m, structure, iterations=erosion)
            assert np.array_equal(eroded == m, expected), (erosion, m)


def test_growing_labels_unclaimed_points_along_the_surface_only():
    # Two rows of points 5 mm apart: a (x < 0.1) and b (x >= 0.2), with a 10 cm gap.
    x = np.concatenate([np.arange(0, 0.1, 0.005), np.arange(0.2, 0.3, 0.005)])
    points = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    instance = np.full(len(x), -1)
    instance[:5] = 0  # the masks covered only the first points of a
    grown = grow_instances(points, instance, radius=0.006, rounds=3)
    assert np.array_equal(np.flatnonzero(grown == 0), np.arange(8))  # three 5 mm steps, no more
    assert np.all(grow_instances(points, instance, radius=0.006, rounds=100)[20:] == -1)  # b is out of reach
    assert np.array_equal(grow_instances(points, instance, radius=0, rounds=3), instance)


def test_segment_rgb_writes_segmentation_and_view_masks(ten_object_dataset, untrained_model, tmp_path):
    split = ten_object_dataset / "test"
    out = tmp_path / "rgb" / "test"
    assert (
        main(["segment", str(split), "--method", "rgb", "--model", str(untrained_model), "--out", str(out), "--quiet"])
        == 0
    )
    scene = load_scene(split / "000000")
    segmentation = load_segmentation(out / "000000", len(CATEGORY_NAMES))
    masks = load_view_masks(out / "000000")
    assert masks.labels.shape == (len(scene.views), 480, 640)
    assert len(segmentation.points) > 1000
    report = tmp_path / "r.json"
    assert main(["evaluate", str(split), "--pred", str(tmp_path / "rgb"), "--json", str(report), "--quiet"]) == 0
    figures = json.loads(report.read_text())
    assert 0.0 <= figures["view_masks"]["rgb"]["test"]["mAP"] <= 1.0
    picture = tmp_path / "masks.png"
    scene_args = [str(split / "000000"), "--masks", str(out / "000000"), "--tile-width", "160"]
    assert main(["preview", *scene_args, "--out", str(picture)]) == 0
    with Image.open(picture) as image:
        assert image.size == (3 * 160, 2 * 120)  # five views and the merged cloud
    assert main(["preview", *scene_args, "--pred", str(out / "000000"), "--out", str(picture)]) != 0  # one picture


def test_training_runs_tunes_h_and_resumes(tiny_dataset, tmp_path):
    config = ImageTrainConfig(epochs=1, batch_size=4, max_train_scenes=2, val_scenes=1)
    first = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    assert [h["epoch"] for h in first["history"]] == [1]
    tried = first["merge_tuning"].values()
    assert len(tried) == len(EROSIONS) * 2 * len(THRESHOLDS)  # both category rules
    best = max(tried, key=lambda r: (r["mAP"], r["AP50"]))
    chosen = (first["erosion"], first["across_categories"], first["chamfer_threshold"])
    assert chosen == (best["erosion"], best["across_categories"], best["h"])
    model = load_rgb_model(tmp_path / "a.pt")
    assert model.config.merge.chamfer_threshold == first["chamfer_threshold"]
    assert model.config.merge.erosion == first["erosion"]
    assert model.config.merge.across_categories == first["across_categories"]
    second = train_rgb_segmentation(tiny_dataset, tmp_path / "b.pt", config, SMALL, progress=False)
    again = load_rgb_model(tmp_path / "b.pt").network
    for (name, a), (_, b) in zip(model.network.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), name
    assert second["history"] == first["history"]
    resumed = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    assert resumed["history"] == first["history"]
    # the mask classifier trains after the network, is kept on resume, and retrains alone when its settings change
    assert [h["epoch"] for h in first["classifier_history"]] == [1]
    assert resumed["classifier_history"] == first["classifier_history"]
    for key, value in model.classifier.state_dict().items():
        assert torch.equal(value, load_rgb_model(tmp_path / "a.pt").classifier.state_dict()[key]), key
    longer = replace(SMALL, naming=replace(SMALL.naming, epochs=2))
    retrained = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, longer, progress=False)
    assert retrained["history"] == first["history"] and len(retrained["classifier_history"]) == 2


def test_training_draws_views_from_another_rendering_of_the_same_scenes(capsys, tiny_dataset, tmp_path):
    ideal = tmp_path / "ideal"  # the training scenes again, with exact depth and colour
    generate_split(ideal, "train", scenes=2, objects=(5, 5), seed=21, config=IDEAL, progress=False)
    config = ImageTrainConfig(epochs=1, batch_size=4, max_train_scenes=2, val_scenes=1)
    plain = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    mixed = train_rgb_segmentation(tiny_dataset, tmp_path / "b.pt", config, SMALL, progress=False, train_also=[ideal])
    assert plain["train_also"] == [] and mixed["train_also"] == ["ideal"]
    a, b = (load_rgb_model(tmp_path / name).network.state_dict() for name in ("a.pt", "b.pt"))
    assert any(not torch.allclose(a[k].float(), b[k].float()) for k in a)  # the exact views were trained on
    # the mask classifier alone learns from the views of another dataset's training scenes
    named = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False, name_also=[ideal])
    assert named["history"] == plain["history"] and named["name_also"] == [{"dataset": str(ideal), "scenes": 2}]
    assert plain["name_also"] == [] and named["classifier_history"] != plain["classifier_history"]
    with pytest.raises(ClutterShapeError, match="--name-also"):
        train_rgb_segmentation(tiny_dataset, tmp_path / "d.pt", config, SMALL, progress=False, name_also=[tiny_dataset])
    other = tmp_path / "other"  # other scenes under the same names
    generate_split(other, "train", scenes=2, objects=(5, 5), seed=23, config=IDEAL, progress=False)
    out = tmp_path / "c.pt"
    args = ["train", "segmentation", str(tiny_dataset), "--out", str(out)]
    code = main([*args, "--method", "rgb", "--train-also", str(other)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "holds another scene" in err[0] and not out.exists()
    code = main([*args, "--train-also", str(ideal)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--method rgb or fused only" in err[0]


def test_hue_rotation_keeps_grey_and_brightness_and_turns_colours():
    rng = np.random.default_rng(2)
    colours = rng.uniform(0, 255, (50, 3))
    turned = colours @ hue_rotation(2.0).T
    luma = np.array([0.299, 0.587, 0.114])
    assert np.allclose(turned @ luma, colours @ luma)
    assert np.allclose(np.full(3, 90.0) @ hue_rotation(2.0).T, 90.0)
    assert np.allclose(colours @ hue_rotation(0.0).T, colours)
    assert np.abs(turned - colours).max() > 50  # saturated colours do change


def test_recolour_instances_gives_each_object_its_own_look_and_keeps_the_background():
    rng = np.random.default_rng(4)
    labels = np.full((6, 8), -1, np.int16)
    labels[:, 2:4], labels[:, 5:8] = 3, 7
    colour = np.tile(np.array([200.0, 40.0, 40.0], np.float32), (6, 8, 1))  # one red everywhere
    luma = np.array([0.299, 0.587, 0.114])
    chroma_of = np.array([[0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])  # YIQ's I and Q rows
    apart, gains, chromas = 0, [], []
    for _ in range(40):
        out = recolour_instances(colour, labels, rng)
        assert np.array_equal(out[labels < 0], colour[labels < 0])
        first, second = out[labels == 3], out[labels == 7]
        assert np.allclose(first, first[0], atol=1e-3) and np.allclose(second, second[0], atol=1e-3)  # per object
        for pixel in (first[0], second[0]):
            gains.append(pixel @ luma / (colour[0, 0] @ luma))
            chromas.append(np.linalg.norm(chroma_of @ pixel) / np.linalg.norm(chroma_of @ colour[0, 0]) / gains[-1])
        apart += int(np.abs(first[0] - second[0]).max() > 20)
    assert apart >= 30  # one red before, two looks of their own now (nearly always)
    assert 0.69 < min(gains) < 0.8 and 1.2 < max(gains) < 1.31  # brightness gain drawn in 0.7-1.3
    assert 0.29 < min(chromas) < 0.5 and 1.3 < max(chromas) < 1.51  # saturation drawn in 0.3-1.5


def test_instance_recolour_option_is_checked(capsys, tiny_dataset, tmp_path):
    out = tmp_path / "m.pt"
    args = ["train", "segmentation", str(tiny_dataset), "--out", str(out)]
    for extra, message in (
        (["--method", "rgb", "--instance-recolour", "1.5"], "share from 0 to 1"),
        (["--method", "rgb", "--instance-recolour", "nan"], "share from 0 to 1"),
        (["--instance-recolour", "0.5"], "--method rgb or fused only"),
    ):
        code = main([*args, *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0] and not out.exists()


def test_depth_normals_of_a_tilted_plane_and_around_holes():
    cols = np.mgrid[0:24, 0:32][1].astype(np.float32)
    depth = torch.from_numpy(0.6 + 0.002 * cols)[None, None]  # slopes away along u: 2 mm a pixel
    depth[0, 0, 10, 10] = 0.0  # one missing measurement
    normals = depth_normals(depth, torch.tensor([300.0]))[0]
    expected = np.array([-0.002 * 300 / 0.62, 0.0, 1.0])
    expected /= np.linalg.norm(expected)
    assert np.allclose(normals[:, 5, 10].numpy(), expected, atol=0.01)  # u = 10: z = 0.62
    assert torch.all(normals[:, 9:12, 9:12] == 0)  # the hole and its neighbours have no normal
    assert torch.allclose(normals.norm(dim=0)[0:8, 0:8], torch.ones(8, 8))
    flat = depth_normals(torch.full((1, 1, 8, 8), 0.7), torch.tensor([300.0]))[0]
    assert torch.allclose(flat, torch.tensor([0.0, 0.0, 1.0])[:, None, None].expand(3, 8, 8))


def test_smoothed_depth_calms_sensor_noise_and_keeps_edges_and_holes():
    rng = np.random.default_rng(0)
    cols = np.mgrid[0:40, 0:40][1].astype(np.float32)
    plane = 0.6 + 0.002 * cols
    plane[:, 30:] = 0.8  # a step of 20 cm: another surface
    plane[5, 5] = 0.0  # a missing measurement
    exact = torch.from_numpy(plane)[None, None]
    noisy = torch.where(exact > 0, exact + torch.from_numpy(rng.normal(0, 0.0013, plane.shape)).float(), exact)
    focal = torch.tensor([300.0])
    reference = depth_normals(exact, focal)

    def median_angle(depth: torch.Tensor) -> float:
        cosine = (depth_normals(depth, focal) * reference)[0].sum(0)[8:32, 8:28]
        return float(torch.rad2deg(torch.acos(cosine.clamp(-1, 1))).median())

    assert median_angle(noisy) > 15  # raw normals of 1.3 mm noise at 2 mm a pixel
    assert median_angle(smooth_depth(noisy, 5, 0.03)) < 5
    smoothed = smooth_depth(exact, 5, 0.03)
    assert torch.equal(smooth_depth(exact, 1, 0.03), exact)
    assert smoothed[0, 0, 5, 5] == 0  # missing stays missing
    assert torch.allclose(smoothed[0, 0, 10:30, 10:26], exact[0, 0, 10:30, 10:26], atol=1e-6)  # a plane stays put
    assert torch.allclose(smoothed[0, 0, :, 30:], exact[0, 0, :, 30:])  # the far surface ignores the near one
    assert float(smoothed[0, 0, 20, 29]) == pytest.approx(0.6 + 0.002 * 28, abs=1e-6)  # edge: 27-29 only


def test_the_shipped_model_segments_a_fresh_scene(ten_object_scene):
    """The model `segment --method rgb` uses by default, trained by `train segmentation
    --method rgb` (README), finds the objects of a fresh 10-object scene of held-out
    instances. Category-blind AP50, as categories of unseen instances are the hard part
    (the real figures come from `evaluate`)."""
    from clutter_shape.dataset.cloud import fuse_scene
    from clutter_shape.segmentation.rgb.model_io import SHIPPED_RGB_MODEL
    from clutter_shape.segmentation.rgb.predict import RGBSegmenter

    assert SHIPPED_RGB_MODEL.is_file() and SHIPPED_RGB_MODEL.stat().st_size < 8e6
    segmenter = RGBSegmenter()
    assert segmenter.model.training["train_scenes"] >= 100
    assert segmenter.naming and segmenter.model.training["classifier_history"][-1]["val_accuracy"] > 0.8
    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=True)
    assert category_blind_ap50(scene, cloud.labels, segmenter.segment(scene, cloud.points)) > 0.5


def category_blind_ap50(scene, labels: np.ndarray, found) -> float:
    """AP50 of the segmentation ``found`` against the fused cloud's ground-truth ``labels`` of
    ``scene``, every instance in one category."""
    from clutter_shape.evaluation.segmentation_ap import SceneInstances, segmentation_ap

    blind = SceneInstances(
        labels,
        {o.inst_id: 0 for o in scene.objects},
        found.instance,
        np.zeros_like(found.instance_category),
        found.instance_score,
    )
    return segmentation_ap([blind], ["object"]).AP50


def merged_measuring_every_pair(points, parts, threshold, across, samples=256):
    """The paper's merging as written: every pair measured whole (the strided chamfer
    estimate), the closest pair below h united, the united one's pairs measured again."""
    from clutter_shape.geometry.chamfer import chamfer_distance, strided

    alive, n = list(parts), len(parts)

    def measured(i, j):
        a, b = points[alive[i].points], points[alive[j].points]
        if alive[i].views & alive[j].views or (not across and alive[i].category != alive[j].category):
            return np.inf
        return chamfer_distance(strided(a, samples), strided(b, samples), cKDTree(a), cKDTree(b))

    distance = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            distance[i, j] = measured(i, j)
    active = np.ones(n, dtype=bool)
    while True:
        masked = np.where(active[:, None] & active[None], distance, np.inf)
        i, j = np.unravel_index(int(np.argmin(masked)), masked.shape)
        if not masked[i, j] < threshold:
            return [alive[k] for k in np.flatnonzero(active)]
        alive[i] = alive[i].united(alive[j])
        active[j], distance[j, :], distance[:, j] = False, np.inf, np.inf
        for k in np.flatnonzero(active):
            if k != i:
                distance[min(i, k), max(i, k)] = measured(min(i, k), max(i, k))


def test_merging_equals_measuring_every_pair_whole(ten_object_scene):
    """The merging refines a pair's bound only while it is the closest: its unions are those
    of measuring every pair to the end, on a real scene's partitions, at several h."""
    from clutter_shape.dataset.cloud import fuse_scene
    from clutter_shape.segmentation.rgb.merge import partitions
    from clutter_shape.segmentation.rgb.predict import RGBSegmenter

    segmenter = RGBSegmenter()
    scene = load_scene(ten_object_scene)
    points = fuse_scene(scene, with_labels=True).points
    parts = partitions(points, scene.views, segmenter.view_masks(scene), segmenter.merge)
    for threshold, across in ((THRESHOLDS[3], False), (segmenter.merge.chamfer_threshold, True)):
        fast = merge_partitions(points, parts, threshold, across)
        slow = merged_measuring_every_pair(points, parts, threshold, across)
        assert len(slow) < len(parts)
        assert [(p.points.tolist(), p.category, p.views) for p in fast] == [
            (p.points.tolist(), p.category, p.views) for p in slow
        ]


def test_merging_at_several_h_in_one_pass_equals_merging_at_each(ten_object_scene):
    """The tuning merges once per scene for every h: the unions below a smaller h are the first
    of a larger one's, so each h's instances are the pass's as they stood when it was reached."""
    from clutter_shape.dataset.cloud import fuse_scene
    from clutter_shape.segmentation.rgb.merge import merge_partitions_at, partitions
    from clutter_shape.segmentation.rgb.predict import RGBSegmenter

    segmenter = RGBSegmenter()
    scene = load_scene(ten_object_scene)
    points = fuse_scene(scene, with_labels=True).points
    parts = partitions(points, scene.views, segmenter.view_masks(scene), segmenter.merge)
    assert len(parts) > 10
    thresholds = [THRESHOLDS[5], THRESHOLDS[0], THRESHOLDS[-1], THRESHOLDS[3], 1e-9]  # in any order
    for across in (False, True):
        together = merge_partitions_at(points, parts, thresholds, across)
        counts = []
        for threshold, merged in zip(thresholds, together, strict=True):
            alone = merge_partitions(points, parts, threshold, across)
            assert [(p.points.tolist(), p.category, p.views, p.scores) for p in merged] == [
                (p.points.tolist(), p.category, p.views, p.scores) for p in alone
            ]
            counts.append(len(merged))
        assert counts[4] == len(parts) and counts[2] < counts[1]  # nothing united below 1e-9; more at larger h
