"""The FS-Net-style baseline of Table III (`pose.direct`): its rotation from two axes, a loss
that forgives exactly the symmetric turns, training with resume, and `predict --method direct`."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from clutter_shape.cli.main import main
from clutter_shape.objects.categories import category_id
from clutter_shape.objects.symmetry import TURN_X, TURN_Z
from clutter_shape.pose.config import DIRECT_TRAIN, PoseNetConfig
from clutter_shape.pose.direct import direct_loss, load_direct_model, rotation_from_axes
from clutter_shape.pose.direct_train import train_direct

TINY = PoseNetConfig(input_points=64, channels=(16, 16), global_width=32, head_width=32, category_width=8)


def turned(axis: str, degrees: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(axis, degrees, degrees=True).as_matrix()


def test_rotation_from_two_axes_is_proper_and_keeps_z():
    z, x = torch.tensor([[0.0, 0.0, 2.0], [1.0, 1.0, 0.0]]), torch.tensor([[1.0, 0.3, 0.5], [0.0, 0.0, 1.0]])
    rotation = rotation_from_axes(z, x)
    assert torch.allclose(rotation @ rotation.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-6)
    assert torch.allclose(torch.linalg.det(rotation), torch.ones(2), atol=1e-6)
    assert torch.allclose(rotation[:, :, 2], torch.nn.functional.normalize(z, dim=-1), atol=1e-6)


def perfect_output(rotation: np.ndarray) -> torch.Tensor:
    """Raw outputs (1, 12) naming ``rotation``, no translation or size residual."""
    return torch.tensor(np.concatenate([rotation[:, 2], rotation[:, 0], np.zeros(6)])[None], dtype=torch.float32)


@pytest.mark.parametrize(
    "category, turn, forgiven",
    [
        ("can", turned("z", 70) @ TURN_X, True),  # any turn about its axis, and upside down
        ("cup", turned("z", 70), True),
        ("cup", TURN_X, False),  # a cup has an opening: upside down is wrong
        ("box", TURN_Z, True),
        ("box", turned("z", 90), False),
        ("mug", turned("z", 30), False),
    ],
)
def test_loss_forgives_exactly_the_symmetric_turns(category, turn, forgiven):
    truth = turned("xyz", (20, -35, 60))
    args = (torch.zeros(1, 3), torch.tensor(truth[None], dtype=torch.float32), torch.zeros(1, 3), torch.zeros(1, 3))
    ids = torch.tensor([category_id(category)])
    loss = direct_loss(perfect_output(truth @ turn), args[0], args[1], args[2], args[3], ids)
    assert (float(loss[0]) < 1e-5) == forgiven


def test_training_learns_and_resumes(tiny_dataset, tmp_path):
    config = replace(DIRECT_TRAIN, epochs=5, batch_size=4, max_train_scenes=2, val_scenes=1, learning_rate=5e-3)
    first = train_direct(tiny_dataset, tmp_path / "direct.pt", config, TINY, progress=False)
    history = first["history"]
    assert [h["epoch"] for h in history] == [1, 2, 3, 4, 5]
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    assert first["final_val"]["size_mm"] > 0
    model = load_direct_model(tmp_path / "direct.pt")
    assert model.config == TINY and set(model.mean_extent) >= {"box", "can", "mug"}
    again = train_direct(tiny_dataset, tmp_path / "direct.pt", config, TINY, progress=False)
    assert again["history"] == history  # the finished checkpoint: nothing left to train


def test_predict_with_the_direct_baseline(tiny_dataset, ten_object_scene, tmp_path):
    config = replace(DIRECT_TRAIN, epochs=1, batch_size=4, max_train_scenes=2, val_scenes=1)
    train_direct(tiny_dataset, tmp_path / "direct.pt", config, TINY, progress=False)
    args = ["predict", str(ten_object_scene), "--out", str(tmp_path / "pred"), "--method", "direct"]
    assert main([*args, "--direct-model", str(tmp_path / "direct.pt"), "--quiet"]) == 0
    objects = json.loads((tmp_path / "pred" / "objects.json").read_text())
    assert objects["method"]["method"] == "direct" and len(objects["objects"]) >= 5
    for entry in objects["objects"]:
        pose, extent = np.asarray(entry["T_world_obj"]), np.asarray(entry["extent"])
        assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6) and np.all(extent > 0)
        assert entry["deformation"]["surface"] == 0.0  # the template stretched to the box, not deformed
