"""Nothing a user hands clutter-shape can run code: every model file, checkpoint and archive
loader refuses a pickled payload in one line, and the payload never runs."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from clutter_shape.cli.main import main
from clutter_shape.dataset.files import load_npz
from clutter_shape.errors import ClutterShapeError
from clutter_shape.pose.direct import load_direct_model
from clutter_shape.pose.model_io import load_pose_model
from clutter_shape.segmentation.model_io import load_model
from clutter_shape.segmentation.rgb.model_io import load_rgb_model
from clutter_shape.shape.model_io import load_shape_model
from clutter_shape.training.checkpoint import read_checkpoint


def _plant(marker: str) -> None:
    Path(marker).write_text("the payload ran")


class Payload:
    """Unpickling this calls ``_plant``: what a planted model file would do to a user."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (_plant, (self.marker,))


def planted_file(path: Path, marker: Path) -> Path:
    """A torch file whose payload, a model-looking dict, runs code when unpickled."""
    torch.save({"format": "clutter-shape-shape/1", "categories": [], "network": Payload(marker)}, path)
    return path


def test_the_payload_runs_when_unpickled(tmp_path):
    """The test's own check: the planted file does run code under a plain ``torch.load``."""
    marker = tmp_path / "ran"
    torch.load(planted_file(tmp_path / "m.pt", marker), weights_only=False)
    assert marker.exists()


@pytest.mark.parametrize(
    "loader",
    [load_model, load_rgb_model, load_shape_model, load_pose_model, load_direct_model],
    ids=["point", "rgb", "shape", "pose", "direct"],
)
def test_every_model_loader_refuses_a_pickled_payload(tmp_path, loader):
    marker = tmp_path / "ran"
    with pytest.raises(ClutterShapeError, match="cannot read") as error:
        loader(planted_file(tmp_path / "m.pt", marker))
    assert "\n" not in str(error.value)
    assert not marker.exists()


def test_a_checkpoint_with_a_pickled_payload_is_refused(tmp_path):
    marker = tmp_path / "ran"
    with pytest.raises(ClutterShapeError, match="cannot read checkpoint"):
        read_checkpoint(planted_file(tmp_path / "m.pt.checkpoint", marker), {})
    assert not marker.exists()


def test_an_archive_with_pickled_objects_is_refused(tmp_path):
    marker = tmp_path / "ran"
    buffer = io.BytesIO()
    np.save(buffer, np.array([Payload(marker)], dtype=object), allow_pickle=True)
    path = tmp_path / "segmentation.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points.npy", buffer.getvalue())
    with pytest.raises(ClutterShapeError, match="corrupt archive"):
        load_npz(path)
    assert not marker.exists()


def test_the_commands_refuse_a_planted_model_in_one_line(tmp_path, capsys, ten_object_scene):
    marker = tmp_path / "ran"
    model = planted_file(tmp_path / "m.pt", marker)
    out = tmp_path / "pred"
    commands = [
        ["predict", ten_object_scene, "--out", out, "--shape-model", model],
        ["predict", ten_object_scene, "--out", out, "--pose-model", model],
        ["segment", ten_object_scene, "--method", "point", "--model", model, "--out", out],
        ["estimate", ten_object_scene, "--segmentation", "gt", "--model", model, "--out", out],
    ]
    for argv in commands:
        assert main([str(a) for a in argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(model) in err[0], err
    assert not marker.exists() and not out.exists()
