"""The fused method end to end on real simulated scenes: a fused network built on an RGB
network computes what that network computes, trains with the affinity loss from it, resumes,
and segments through the command; the options that belong to it are checked."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from test_rgb_segmentation import SMALL

from clutter_shape.cli.main import main
from clutter_shape.dataset.predictions import load_segmentation
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.library import file_sha256
from clutter_shape.segmentation.fused.config import FusionConfig
from clutter_shape.segmentation.fused.network import FusedImageNet, load_rgb_weights
from clutter_shape.segmentation.model_io import SHIPPED_POINT_MODEL
from clutter_shape.segmentation.rgb.config import ImageTrainConfig
from clutter_shape.segmentation.rgb.data import context_input, network_input, scene_view_images
from clutter_shape.segmentation.rgb.model_io import load_rgb_model
from clutter_shape.segmentation.rgb.network import ImageInstanceNet
from clutter_shape.segmentation.rgb.train import train_rgb_segmentation

FUSION = FusionConfig(width=8, kernel=3)
TRAIN = ImageTrainConfig(epochs=1, batch_size=4, max_train_scenes=2, val_scenes=1)


@pytest.fixture(scope="module")
def rgb_model(tiny_dataset, tmp_path_factory):
    path = tmp_path_factory.mktemp("fused") / "rgb.pt"
    train_rgb_segmentation(tiny_dataset, path, TRAIN, SMALL, progress=False)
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
        (["segment", "{scene}", "--method", "fused", "--out", "{tmp}/p"], "needs --model"),
        (["segment", "{scene}", "--method", "fused", "--model", "{rgb}", "--out", "{tmp}/p"], "not a fused one"),
        (["segment", "{scene}", "--method", "rgb", "--point-model", "{rgb}", "--out", "{tmp}/p"], "--point-model"),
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
def test_fused_options_are_checked(argv, message, rgb_model, tiny_dataset, tmp_path, capsys):
    values = {"scene": tiny_dataset / "val" / "000000", "tmp": tmp_path, "rgb": rgb_model, "data": tiny_dataset}
    assert main([a.format(**values) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "p").exists() and not (tmp_path / "m.pt").exists()
