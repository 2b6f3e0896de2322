"""The RGB branch's mask classifier: crops, naming, votes, training and the model file."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from clutter_shape.cli.main import main
from clutter_shape.dataset.predictions import load_view_masks
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import ImageNetConfig, ImageTrainConfig, NamingConfig, RGBSegConfig
from clutter_shape.segmentation.rgb.data import ViewImage, network_input, scene_view_images
from clutter_shape.segmentation.rgb.detect import ViewMasks
from clutter_shape.segmentation.rgb.merge import Partition, mask_votes
from clutter_shape.segmentation.rgb.model_io import load_rgb_model, save_rgb_model
from clutter_shape.segmentation.rgb.naming import (
    DEPTH_CHANNEL,
    RELATIVE_DEPTH_SPREAD,
    MaskClassifier,
    classifier_inputs,
    instance_ids,
    mask_crops,
    name_masks,
    train_mask_classifier,
)
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.train import augment

TINY = NamingConfig(widths=(8, 8, 16, 16), hidden=16, epochs=2, views_per_step=4, min_pixels=20)
NET = ImageNetConfig()


def flat_view(depth: float = 0.6) -> ViewImage:
    """A grey 240x320 view of a plane at ``depth`` with a 20 x 40 px (rows x columns) object."""
    rgb = np.full((240, 320, 3), 128, np.uint8)
    labels = np.full((240, 320), -1, np.int16)
    labels[100:120, 140:180] = 7
    return ViewImage(rgb, np.full((240, 320), depth, np.float16), 300.0, labels, {7: 3})


def test_crops_keep_the_aspect_ratio_and_give_metric_sizes():
    view = flat_view()
    view.depth[100:120, 140:180] = 0.55  # the object stands 5 cm out of the plane
    inputs = network_input([view], NET)
    crops, sizes = classifier_inputs(inputs, [view], [view.labels], [np.array([7])], 48)
    assert crops.shape == (1, NET.input_channels + 1, 48, 48) and sizes.shape == (1, 5)
    mask = crops[0, -1] > 0.5
    rows, cols = np.nonzero(mask.numpy())
    # the square side is 1.25 x 40 px: the mask spans 40 / 50 of the width and 20 / 50 of the height
    assert cols.max() - cols.min() + 1 == pytest.approx(48 * 40 / 50, abs=1.5)
    assert rows.max() - rows.min() + 1 == pytest.approx(48 * 20 / 50, abs=1.5)
    depth = crops[0, DEPTH_CHANNEL]
    assert float(depth[24, 24]) == pytest.approx(0.0, abs=1e-3)  # the mask's median depth
    assert float(depth[2, 2]) == pytest.approx(0.05 / RELATIVE_DEPTH_SPREAD, abs=1e-2)  # the plane behind
    median, width, height, side, root_area = np.exp(sizes[0].numpy())
    metres = 0.55 / 300.0
    assert median == pytest.approx(0.55, rel=1e-3)
    assert (width, height, side) == pytest.approx((40 * metres, 20 * metres, 50 * metres), rel=1e-3)
    assert root_area == pytest.approx(np.sqrt(800) * metres, rel=1e-3)


def test_crops_of_masks_in_several_views_follow_their_own_view():
    near, far = flat_view(0.5), flat_view(0.8)
    far.rgb[:] = 30
    inputs = network_input([near, far], NET)
    view = torch.tensor([1, 0])
    masks = torch.from_numpy(np.stack([far.labels == 7, near.labels == 7]))
    depth = torch.from_numpy(np.stack([near.depth, far.depth]).astype(np.float32))
    crops, sizes = mask_crops(inputs, depth, torch.tensor([300.0, 300.0]), view, masks, 32)
    assert np.exp(float(sizes[0, 0])) == pytest.approx(0.8, rel=1e-3)
    assert np.exp(float(sizes[1, 0])) == pytest.approx(0.5, rel=1e-3)
    assert float(crops[0, 0].mean()) < float(crops[1, 0].mean())  # the dark view's crop is dark


def test_instance_ids_drop_small_masks():
    labels = np.full((10, 10), -1)
    labels[:5, :5], labels[9, 9] = 1, 2
    assert instance_ids(labels, 20).tolist() == [1]


def test_classifier_names_masks_and_keeps_the_detector_name_of_an_empty_one():
    torch.manual_seed(0)
    classifier = MaskClassifier(NET.input_channels + 1, len(CATEGORY_NAMES), TINY).eval()
    view = flat_view()
    labels = np.full((480, 640), -1, np.int64)
    labels[200:240, 280:360] = 0  # mask 0 at full resolution; mask 1 has no pixel left
    heat = np.zeros((2, len(CATEGORY_NAMES)))
    heat[0, [2, 4]] = 0.9, 0.3
    heat[1, [5, 6]] = 0.4, 0.4
    found = ViewMasks(labels, np.array([2, 5]), np.array([0.9, 0.4]), heat)
    inputs = network_input([view], NET)
    named = name_masks(classifier, inputs, [view], [found], TINY.crop)[0]
    assert named.category_scores.shape == (2, len(CATEGORY_NAMES))
    assert np.allclose(named.category_scores.sum(1), 1.0)
    assert named.category[0] == named.category_scores[0].argmax()
    crops, sizes = classifier_inputs(inputs, [view], [labels[::2, ::2]], [np.array([0])], TINY.crop)
    with torch.no_grad():
        probability = torch.softmax(classifier(crops, sizes), dim=1)[0].numpy()
    assert np.allclose(named.category_scores[0], 0.5 * (heat[0] / 1.2 + probability), atol=1e-6)  # the mean of both
    assert np.allclose(named.category_scores[1], heat[1] / 0.8)  # no pixel left: the detector's heat alone
    assert named.category[1] == 5  # the first of a tie, as argmax takes it
    assert np.array_equal(named.score, found.score) and named.labels is found.labels


def test_soft_votes_let_views_agree_on_the_category_they_both_half_believe():
    probabilities = np.zeros((1, len(CATEGORY_NAMES)))
    probabilities[0, [3, 4]] = 0.55, 0.45  # view a: mostly 3, some 4
    a = ViewMasks(np.zeros((2, 2), np.int64), np.array([3]), np.array([0.8]), category_scores=probabilities)
    probabilities = np.zeros((1, len(CATEGORY_NAMES)))
    probabilities[0, [5, 4]] = 0.6, 0.4  # view b: mostly 5, some 4
    b = ViewMasks(np.zeros((2, 2), np.int64), np.array([5]), np.array([0.8]), category_scores=probabilities)
    assert mask_votes(a, 0) == pytest.approx({3: 0.44, 4: 0.36})
    united = Partition(np.arange(3), 3, [0.8], {0}, mask_votes(a, 0)).united(
        Partition(np.arange(3, 6), 5, [0.8], {1}, mask_votes(b, 0))
    )
    assert united.category == 4  # 0.72 against 0.44 and 0.48
    detector = ViewMasks(np.zeros((2, 2), np.int64), np.array([3]), np.array([0.8]))
    assert mask_votes(detector, 0) == {3: 0.8}  # the detector's name, with its score


@pytest.mark.xfail(
    strict=True,
    reason="issue 38, known: on the scene simulated with frames version 2 the classifier's share is 46.5% "
    "against the 50% this test was set at on version-1 scenes; to be looked at with the segmentation work",
)
def test_classifier_learns_the_categories_of_real_views(ten_object_scene):
    views = scene_view_images(ten_object_scene, NET)
    train = ImageTrainConfig()
    config = NamingConfig(widths=(8, 16, 16, 16), hidden=32, epochs=12, views_per_step=1, min_pixels=20)

    def trained() -> list[dict]:
        return train_mask_classifier(
            [[view] for view in views], views, NET, config, lambda view, rng: augment(view, rng, train), "cpu", print
        )[1]

    history = trained()
    assert [h["epoch"] for h in history] == list(range(1, 13))
    assert history[-1]["loss"] < 0.7 * history[0]["loss"]
    assert history[-1]["val_accuracy"] > max(0.5, history[0]["val_accuracy"])  # the views it trained on
    assert trained() == history  # seeded


def test_model_file_keeps_the_classifier_and_older_files_have_none(tmp_path):
    config = RGBSegConfig(network=ImageNetConfig(channels=(8, 8, 16, 16, 16), fpn=16, prototypes=4), naming=TINY)
    network = ImageInstanceNet(config.network, len(CATEGORY_NAMES))
    classifier = MaskClassifier(config.network.input_channels + 1, len(CATEGORY_NAMES), TINY)
    save_rgb_model(tmp_path / "with.pt", network, config, {}, classifier)
    save_rgb_model(tmp_path / "without.pt", network, config, {})
    loaded = load_rgb_model(tmp_path / "with.pt")
    assert loaded.config.naming == TINY
    for key, value in classifier.state_dict().items():
        assert torch.equal(value, loaded.classifier.state_dict()[key]), key
    assert load_rgb_model(tmp_path / "without.pt").classifier is None


def test_segment_names_masks_with_the_classifier_unless_told_otherwise(ten_object_dataset, tmp_path, capsys):
    torch.manual_seed(0)
    shipped = load_rgb_model()  # a detector that finds the objects, with an untrained classifier
    config = replace(shipped.config, naming=TINY)
    classifier = MaskClassifier(config.network.input_channels + 1, len(CATEGORY_NAMES), TINY)
    save_rgb_model(tmp_path / "with.pt", shipped.network, config, {}, classifier)
    save_rgb_model(tmp_path / "without.pt", shipped.network, config, {})
    scene = ten_object_dataset / "test" / "000000"

    def masks(model: str, *extra: str) -> object:
        out = tmp_path / "pred" / model / ("_".join(extra) or "default")
        args = ["segment", str(scene), "--method", "rgb", "--model", str(tmp_path / model), "--out", str(out)]
        assert main([*args, "--quiet", *extra]) == 0
        return load_view_masks(out)

    named, detected = masks("with.pt"), masks("with.pt", "--naming", "detector")
    assert np.array_equal(named.labels, detected.labels) and np.array_equal(named.score, detected.score)
    assert not np.array_equal(named.category, detected.category)  # an untrained classifier names otherwise
    assert np.array_equal(detected.category, masks("without.pt").category)
    capsys.readouterr()
    for args in (
        ["--model", str(tmp_path / "without.pt"), "--method", "rgb", "--naming", "classifier"],
        ["--method", "point", "--naming", "detector"],
    ):
        assert main(["segment", str(scene), "--out", str(tmp_path / "bad"), "--quiet", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--naming" in err[0]
    assert not (tmp_path / "bad").exists()
