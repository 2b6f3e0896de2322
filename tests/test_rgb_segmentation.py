"""The RGB branch: the Yolact-style network, decoding, projection and merging, the commands."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from clutter_shape.cli.main import main
from clutter_shape.dataset.predictions import load_segmentation, load_view_masks
from clutter_shape.dataset.reader import load_scene
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import DetectConfig, ImageNetConfig, ImageTrainConfig, RGBSegConfig
from clutter_shape.segmentation.rgb.data import network_input, scene_view_images
from clutter_shape.segmentation.rgb.detect import detect, fast_nms
from clutter_shape.segmentation.rgb.merge import Partition, merge_partitions, segmentation_from_partitions
from clutter_shape.segmentation.rgb.model_io import load_rgb_model, save_rgb_model
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.targets import build_targets, losses
from clutter_shape.segmentation.rgb.train import train_rgb_segmentation

SMALL = RGBSegConfig(network=ImageNetConfig(channels=(8, 8, 16, 16, 16), fpn=16, prototypes=4))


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


def test_detect_assembles_cropped_masks_and_suppresses_duplicates():
    """Hand-made outputs: one centre peak of category 2 whose coefficients select a prototype
    covering a square; the mask is cut to the predicted box."""
    k, h8, w8 = 2, 30, 40
    prototypes = torch.zeros(1, k, 120, 160)
    prototypes[0, 0, 20:60, 40:80] = 10.0  # a 40x40 square at stride 2 (80x80 input pixels)
    prototypes[0, 0, 20:60, 100:140] = 10.0  # a second blob outside the box: cropped away
    heatmap = torch.full((1, len(CATEGORY_NAMES), h8, w8), -10.0)
    heatmap[0, 2, 10, 15] = 5.0  # centre at input pixel (84, 124)
    box = torch.zeros(1, 4, h8, w8)
    box[0, 0, 10, 15] = box[0, 1, 10, 15] = np.log(10.0)  # 80x80 input pixels
    box[0, 2, 10, 15] = box[0, 3, 10, 15] = 0.0
    coefficients = torch.zeros(1, k, h8, w8)
    coefficients[0, :, 10, 15] = torch.tensor([1.0, 0.0])
    outputs = {"prototypes": prototypes, "heatmap": heatmap, "box": box, "coefficients": coefficients}
    found = detect(outputs, 0, DetectConfig(), (240, 320))
    assert list(found.category) == [2] and found.score[0] > 0.99
    rows, cols = np.nonzero(found.masks[0])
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
    segmentation = segmentation_from_partitions(points, merged, num_views=3, min_points=20)
    assert len(segmentation.instance_category) == 2  # the category-5 partition lost its points to b
    assert np.all(segmentation.instance >= 0)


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


def test_training_runs_tunes_h_and_resumes(tiny_dataset, tmp_path):
    config = ImageTrainConfig(epochs=1, batch_size=4, max_train_scenes=2, val_scenes=1)
    first = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    assert [h["epoch"] for h in first["history"]] == [1]
    assert first["chamfer_threshold"] in [float(k) for k in first["threshold_tuning"]]
    model = load_rgb_model(tmp_path / "a.pt")
    assert model.config.merge.chamfer_threshold == first["chamfer_threshold"]
    second = train_rgb_segmentation(tiny_dataset, tmp_path / "b.pt", config, SMALL, progress=False)
    again = load_rgb_model(tmp_path / "b.pt").network
    for (name, a), (_, b) in zip(model.network.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), name
    assert second["history"] == first["history"]
    resumed = train_rgb_segmentation(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    assert resumed["history"] == first["history"]
