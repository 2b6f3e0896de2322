"""The fused method end to end on real simulated scenes: a fused network built on an RGB
network computes what that network computes, trains with the affinity loss from it, resumes,
and segments through the command; the options that belong to it are checked."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from test_rgb_segmentation import SMALL, category_blind_ap50

from clutter_shape.cli.main import main
from clutter_shape.dataset import layout
from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.predictions import load_segmentation
from clutter_shape.dataset.reader import SceneData, load_scene
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.library import file_sha256
from clutter_shape.segmentation.fused.config import FusionConfig
from clutter_shape.segmentation.fused.network import FusedImageNet, load_rgb_weights
from clutter_shape.segmentation.fused.predict import FusedSegmenter
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL
from clutter_shape.segmentation.rgb.config import ImageTrainConfig
from clutter_shape.segmentation.rgb.data import context_input, network_input, scene_view_images
from clutter_shape.segmentation.rgb.model_io import SHIPPED_FUSED_MODEL, load_rgb_model
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.train import train_rgb_segmentation

FUSION = FusionConfig(width=8, kernel=3)
TRAIN = ImageTrainConfig(epochs=1, batch_size=4, max_train_scenes=2, val_scenes=1)


@pytest.fixture(scope="module")
def rgb_model(tiny_dataset, tmp_path_factory):
    path = tmp_path_factory.mktemp("fused") / "rgb.pt"
    train_rgb_segmentation(tiny_dataset, path, TRAIN, SMALL, progress=False)
    return path


@pytest.fixture(scope="module")
def other_point_model(tmp_path_factory):
    """The shipped point model's weights in another file (another SHA-256): a point model the
    shipped fused model was not trained with."""
    payload = torch.load(SHIPPED_POINT_MODEL, map_location="cpu", weights_only=True)
    payload["training"] = {**payload.get("training", {}), "copied": True}
    path = tmp_path_factory.mktemp("other_point") / "point.pt"
    torch.save(payload, path)
    return path


def test_a_fused_network_on_rgb_weights_computes_what_the_rgb_network_does(ten_object_scene):
    torch.manual_seed(0)
    rgb = ImageInstanceNet(SMALL.network, len(CATEGORY_NAMES)).eval()
    fused = FusedImageNet(SMALL.network, len(CATEGORY_NAMES), FUSION).eval()
    load_rgb_weights(fused, rgb.state_dict())
    views = scene_view_images(ten_object_scene, SMALL.network)[:2]
    inputs = network_input(views, SMALL.network)
    context = torch.rand(2, FUSION.point_features + 1, 30, 40)
    with torch.no_grad():
        a, b = rgb(inputs), fused(inputs, context)
    for key, value in a.items():
        assert torch.equal(value, b[key]), key
    assert b["affinity"].shape == (2, 1200, 1200)
    with pytest.raises(ValueError, match="not the weights of an RGB network"):
        load_rgb_weights(fused, {k: v for k, v in rgb.state_dict().items() if not k.startswith("heatmap")})
    with pytest.raises(ValueError, match="point features"):
        fused(inputs)


def test_fused_training_starts_from_the_rgb_model_resumes_and_segments(rgb_model, tiny_dataset, tmp_path, capsys):
    config = replace(SMALL, fusion=FUSION)
    out = tmp_path / "fused.pt"
    first = train_rgb_segmentation(tiny_dataset, out, TRAIN, config, progress=False, start_from=rgb_model)
    start = first["fusion_start"]
    assert start["rgb_model_sha256"] == file_sha256(rgb_model)
    assert start["point_model_sha256"] == file_sha256(SHIPPED_POINT_MODEL)
    assert first["history"][0]["affinity"] > 0 and first["history"][0]["affinity_ce"] > 0
    fused, rgb = load_rgb_model(out), load_rgb_model(rgb_model)
    assert isinstance(fused.network, FusedImageNet) and fused.config.fusion == FUSION
    # the mask classifier learns from ground truth alone: the RGB model's is kept
    for key, value in rgb.classifier.state_dict().items():
        assert torch.equal(value, fused.classifier.state_dict()[key]), key
    # fine-tuning moved the 2D network's weights from where they started
    moved = [k for k, v in rgb.network.state_dict().items() if not torch.equal(v, fused.network.state_dict()[k])]
    assert moved
    resumed = train_rgb_segmentation(tiny_dataset, out, TRAIN, config, progress=False, start_from=rgb_model)
    assert resumed["history"] == first["history"]
    views = scene_view_images(tiny_dataset / "val" / "000000", SMALL.network)
    assert context_input(views) is None  # the views carry no point features until the fused method adds them

    scene = tiny_dataset / "val" / "000000"
    assert main(["segment", str(scene), "--method", "fused", "--model", str(out), "--out", str(tmp_path / "p")]) == 0
    segmentation = load_segmentation(tmp_path / "p")
    assert len(segmentation.points) > 1000
    capsys.readouterr()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["segment", "{scene}", "--method", "fused", "--point-model", "{other_point}", "--out", "{tmp}/p"], "another"),
        (["segment", "{scene}", "--method", "fused", "--model", "{rgb}", "--out", "{tmp}/p"], "not a fused one"),
        (["segment", "{scene}", "--method", "rgb", "--model", "{fused}", "--out", "{tmp}/p"], "not an RGB one"),
        (["segment", "{scene}", "--method", "rgb", "--point-model", "{rgb}", "--out", "{tmp}/p"], "--point-model"),
        (["segment", "{scene}", "--method", "point", "--refiner-weight", "0.5", "--out", "{tmp}/p"], "belongs to"),
        (["segment", "{scene}", "--method", "fused", "--refiner-weight", "1.5", "--out", "{tmp}/p"], "0..1"),
        (
            ["train", "segmentation", "{data}", "--method", "rgb", "--start-from", "{rgb}", "--out", "{tmp}/m.pt"],
            "fused only",
        ),
        (
            [
                "train",
                "segmentation",
                "{data}",
                "--method",
                "fused",
                "--start-from",
                "{tmp}/none.pt",
                "--out",
                "{tmp}/m.pt",
            ],
            "not found",
        ),
        (
            ["train", "segmentation", "{data}", "--method", "fused", "--affinity-lambda", "nan", "--out", "{tmp}/m.pt"],
            "0 or more",
        ),
    ],
)
def test_fused_options_are_checked(argv, message, rgb_model, other_point_model, tiny_dataset, tmp_path, capsys):
    values = {
        "scene": tiny_dataset / "val" / "000000",
        "tmp": tmp_path,
        "rgb": rgb_model,
        "data": tiny_dataset,
        "other_point": other_point_model,
        "fused": SHIPPED_FUSED_MODEL,
    }
    assert main([a.format(**values) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "p").exists() and not (tmp_path / "m.pt").exists()


def touching_pair(labels: np.ndarray) -> tuple[int, int]:
    """The two ground-truth instances of a view's ``labels`` with the longest common border."""
    contact: dict[tuple[int, int], int] = {}
    for a, b in ((labels[:, :-1], labels[:, 1:]), (labels[:-1], labels[1:])):
        border = (a >= 0) & (b >= 0) & (a != b)
        pairs, counts = np.unique(np.sort(np.stack([a[border], b[border]], 1), axis=1), axis=0, return_counts=True)
        for pair, count in zip(map(tuple, pairs), counts, strict=True):
            contact[pair] = contact.get(pair, 0) + int(count)
    return max(contact, key=contact.get)


def paint_alike(scene_dir: Path, out: Path, instances: tuple[int, int]) -> SceneData:
    """A copy of the scene in which both ``instances`` have one colour in every view (each
    pixel keeps its brightness, so shading stays): two same-coloured objects that touch."""
    shutil.copytree(scene_dir, out)
    scene = load_scene(out)
    for view in scene.views:
        image = view.rgb.astype(np.float64)
        painted = np.isin(view.labels, instances)
        image[painted] = image[painted].mean(1, keepdims=True) * np.array([0.9, 0.8, 0.7])
        Image.fromarray(image.round().astype(np.uint8)).save(layout.rgb_path(out, view.view_id))
    return load_scene(out)


def pair_disagreement(a: np.ndarray, b: np.ndarray, region: np.ndarray) -> float:
    """Of pixel pairs in ``region``, the share one labelling puts in one mask and the other does not."""
    i, j = np.random.default_rng(0).integers(int(region.sum()), size=(2, 20000))
    a, b = a[region], b[region]
    return float(np.mean(((a[i] == a[j]) & (a[i] >= 0)) != ((b[i] == b[j]) & (b[i] >= 0))))


def test_the_shipped_fused_model_segments_a_fresh_scene(ten_object_scene):
    """The model `segment --method fused` uses by default, trained by `train segmentation
    --method fused` from the shipped RGB model with the shipped point model's features
    (README), finds the objects of a fresh 10-object scene of held-out instances."""
    assert SHIPPED_FUSED_MODEL.is_file() and SHIPPED_FUSED_MODEL.stat().st_size < 8e6
    segmenter = FusedSegmenter()
    start = segmenter.model.training["fusion_start"]
    assert start["point_model_sha256"] == file_sha256(SHIPPED_POINT_MODEL)
    assert segmenter.model.training["train_scenes"] >= 100 and segmenter.model.config.fusion.context == "points"
    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=True)
    found = segmenter.segment(scene, cloud.points, segmenter.view_masks(scene, cloud))
    assert category_blind_ap50(scene, cloud.labels, found) > 0.5


def test_fused_masks_differ_from_rgb_where_same_coloured_objects_touch(ten_object_scene, tmp_path):
    """Two touching objects of a real simulated scene painted one colour: the colour image no
    longer tells them apart, the point features do, and the fused model's masks there are not
    the RGB model's."""
    from clutter_shape.segmentation.rgb.predict import RGBSegmenter

    original = load_scene(ten_object_scene)
    pair = touching_pair(original.views[0].labels)
    scene = paint_alike(ten_object_scene, tmp_path / "scene", pair)
    assert not np.array_equal(scene.views[0].rgb, original.views[0].rgb)
    cloud = fuse_scene(scene, with_labels=False)
    rgb, fused = RGBSegmenter().view_masks(scene, cloud), FusedSegmenter().view_masks(scene, cloud)
    differ = []
    for k, view in enumerate(scene.views):
        region = np.isin(view.labels, pair)
        if region.sum() > 1000 and all((view.labels == i).any() for i in pair):
            differ.append(pair_disagreement(rgb[k].labels, fused[k].labels, region))
    assert differ and max(differ) > 0.01, differ


def test_the_refiner_names_and_scores_instances_without_moving_them(ten_object_scene):
    """Ground-truth instances of a fresh scene, all given one wrong category: the shipped point
    model's refiner names most of them right, the masks stay, and weight 0 changes nothing."""
    from clutter_shape.dataset.predictions import Segmentation
    from clutter_shape.objects.categories import category_id
    from clutter_shape.segmentation.fused.naming import RefinerNaming, refine_instances
    from clutter_shape.segmentation.predict import PointSegmenter

    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=True)
    ids = sorted(i for i in np.unique(cloud.labels) if i >= 0 and (cloud.labels == i).sum() >= 50)
    instance = np.full(len(cloud.points), -1, dtype=np.int64)
    for k, i in enumerate(ids):
        instance[cloud.labels == i] = k
    by_id = {o.inst_id: category_id(o.category) for o in scene.objects}
    truth = np.array([by_id[i] for i in ids])
    wrong = (truth + 1) % len(CATEGORY_NAMES)
    given = Segmentation(cloud.points, instance, np.where(instance >= 0, wrong[instance], -1), wrong, np.ones(len(ids)))
    points = PointSegmenter()
    assert refine_instances(given, points, RefinerNaming(0.0)) is given
    named = refine_instances(given, points, RefinerNaming(1.0))
    assert np.array_equal(named.instance, given.instance)
    assert np.mean(named.instance_category == truth) >= 0.6
    assert np.all((named.instance_score >= 0) & (named.instance_score <= 1)) and named.instance_score.std() > 0
    assert np.array_equal(named.category[instance >= 0], named.instance_category[instance[instance >= 0]])
    with pytest.raises(ValueError, match="0..1"):
        RefinerNaming(1.5)
    with pytest.raises(ValueError, match="at least one view"):
        RefinerNaming(0.6, views=0)
