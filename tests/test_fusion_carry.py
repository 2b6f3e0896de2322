"""Carrying per-point features into the views: hand-made cells, and a real simulated scene."""

import numpy as np
import pytest
import torch

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene
from clutter_shape.segmentation.fused.carry import feature_cells, point_context, pool_point_features

CELLS = (30, 40)


def test_a_cell_holds_the_mean_feature_of_its_points_and_a_flag_that_it_holds_any():
    features = torch.tensor([[1.0, 0.0], [3.0, 4.0], [5.0, 6.0]])
    cells = torch.tensor([[0, 0, 1], [-1, 1, -1]])  # view 0: points 0, 1 in cell 0, point 2 in cell 1
    maps = pool_point_features(features, cells, (1, 2))
    assert maps.shape == (2, 3, 1, 2)
    assert torch.equal(maps[0, :, 0, 0], torch.tensor([2.0, 2.0, 1.0]))
    assert torch.equal(maps[0, :, 0, 1], torch.tensor([5.0, 6.0, 1.0]))
    assert torch.equal(maps[1, :, 0, 0], torch.tensor([0.0, 0.0, 0.0]))  # no point: empty
    assert torch.equal(maps[1, :, 0, 1], torch.tensor([3.0, 4.0, 1.0]))
    with pytest.raises(ValueError, match="point features for"):
        pool_point_features(features[:2], cells, (1, 2))


def test_points_carried_into_a_real_scene_land_on_their_own_objects(ten_object_scene):
    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=True)
    cells = feature_cells(cloud.points, scene.views, CELLS)
    assert cells.shape == (len(scene.views), len(cloud))
    seen = (cells >= 0).mean(axis=1)
    assert bool((seen > 0.1).all()), seen  # every view sees a good part of the cloud
    assert (cells >= 0).any(axis=0).mean() > 0.99  # and every point is seen by some view
    # one-hot ground-truth instances as the features: each cell's likeliest instance is the
    # instance most of the cell's own pixels show, wherever the cell lies well inside an object
    instances = int(cloud.labels.max()) + 1
    onehot = torch.zeros((len(cloud), instances + 1))
    onehot[torch.arange(len(cloud)), torch.from_numpy(cloud.labels.astype(np.int64)) + 1] = 1.0
    maps = point_context(cloud.points, onehot.numpy(), scene.views, CELLS).astype(np.float32)
    assert maps.shape == (len(scene.views), instances + 2, *CELLS)
    assert np.array_equal(maps[:, -1] > 0, np.stack([np.isin(np.arange(1200), c).reshape(CELLS) for c in cells]))
    maps = maps[:, :-1]
    agree, total = 0, 0
    for k, view in enumerate(scene.views):
        blocks = view.labels.reshape(CELLS[0], 16, CELLS[1], 16).transpose(0, 2, 1, 3).reshape(*CELLS, 256)
        for r, c in zip(*np.nonzero((blocks == blocks[..., :1]).all(axis=2) & (blocks[..., 0] >= 0)), strict=True):
            total += 1
            agree += int(maps[k, :, r, c].argmax() - 1 == blocks[r, c, 0])
    assert total > 200
    assert agree / total > 0.97, agree / total


def test_an_image_that_does_not_divide_into_the_cells_is_refused(ten_object_scene):
    scene = load_scene(ten_object_scene)
    with pytest.raises(ValueError, match="does not divide"):
        feature_cells(np.zeros((1, 3)), scene.views[:1], (7, 40))
