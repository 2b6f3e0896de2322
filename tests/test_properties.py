"""Property-based tests (hypothesis) of the metrics and the prediction readers: what must hold
for every input, not for the few a hand-written test thinks of."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from clutter_shape.dataset.files import load_json
from clutter_shape.dataset.predictions import (
    Segmentation,
    ViewMaskSet,
    load_segmentation,
    load_view_masks,
    save_segmentation,
    save_view_masks,
)
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.segmentation_ap import SceneInstances, segmentation_ap
from clutter_shape.geometry.box_iou import box_iou
from clutter_shape.geometry.chamfer import chamfer_distance
from clutter_shape.geometry.transforms import make_transform

CATEGORIES = ("a", "b", "c")
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@st.composite
def labelled_scene(draw) -> tuple[np.ndarray, dict[int, int]]:
    """Ground-truth instance labels of a cloud (-1: no object) and each instance's category,
    every instance large enough to count (min_gt_points)."""
    count = draw(st.integers(1, 6))
    sizes = draw(st.lists(st.integers(60, 120), min_size=count, max_size=count))
    background = draw(st.integers(0, 80))
    labels = np.concatenate([np.full(s, i) for i, s in enumerate(sizes)] + [np.full(background, -1)])
    order = draw(st.permutations(range(len(labels))))
    categories = {i: draw(st.integers(0, len(CATEGORIES) - 1)) for i in range(count)}
    return labels[np.asarray(order)], categories


@FAST
@given(labelled_scene(), st.data())
def test_a_perfect_prediction_scores_100_under_any_numbering(scene, data):
    labels, categories = scene
    count = len(categories)
    numbering = np.asarray(data.draw(st.permutations(range(count))))  # predicted id of each true instance
    predicted = np.where(labels >= 0, numbering[np.maximum(labels, 0)], -1)
    pred_category = np.empty(count, dtype=np.int64)
    pred_category[numbering] = [categories[i] for i in range(count)]
    scores = np.asarray(data.draw(st.lists(st.floats(0.01, 1.0), min_size=count, max_size=count)))
    result = segmentation_ap([SceneInstances(labels, categories, predicted, pred_category, scores)], CATEGORIES)
    assert result.mAP == result.AP25 == result.AP50 == 1.0


@FAST
@given(labelled_scene())
def test_predicting_nothing_scores_0(scene):
    labels, categories = scene
    empty = SceneInstances(labels, categories, np.full(len(labels), -1), np.zeros(0, np.int64), np.zeros(0))
    assert segmentation_ap([empty], CATEGORIES).mAP == 0.0


angles = st.floats(-np.pi, np.pi, allow_nan=False)
centres = arrays(np.float64, 3, elements=st.floats(-0.1, 0.1))
extents = arrays(np.float64, 3, elements=st.floats(0.01, 0.2))


def pose_of(angles_xyz: tuple[float, float, float], centre: np.ndarray) -> np.ndarray:
    ax, ay, az = angles_xyz
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return make_transform(rz @ ry @ rx, centre)


@FAST
@given(st.tuples(angles, angles, angles), centres, extents, st.tuples(angles, angles, angles), centres, extents)
def test_box_iou_is_symmetric_at_most_1_and_1_for_a_box_with_itself(ra, ca, ea, rb, cb, eb):
    a, b = pose_of(ra, ca), pose_of(rb, cb)
    forward, backward = box_iou(a, ea, b, eb), box_iou(b, eb, a, ea)
    assert 0.0 <= forward <= 1.0
    assert abs(forward - backward) < 1e-9
    assert abs(box_iou(a, ea, a, ea) - 1.0) < 1e-9


@FAST
@given(st.tuples(angles, angles, angles), centres, extents, st.floats(1.05, 2.0))
def test_a_box_inside_another_has_the_volume_ratio_as_iou(rotation, centre, extent, grow):
    pose = pose_of(rotation, centre)
    assert abs(box_iou(pose, extent, pose, extent * grow) - 1.0 / grow**3) < 1e-6


point_sets = arrays(
    np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=st.integers(-100, 100).map(lambda v: v / 100)
)
"""Points on a centimetre grid: two different points are at least 1 cm apart, so a squared
distance never underflows to 0 (1e-200 apart would)."""


@FAST
@given(point_sets, point_sets)
def test_chamfer_is_nonnegative_symmetric_and_0_only_for_equal_sets(a, b):
    forward = chamfer_distance(a, b)
    assert forward >= 0.0 and abs(forward - chamfer_distance(b, a)) < 1e-12
    assert chamfer_distance(a, a) == 0.0
    same_set = {tuple(p) for p in a} == {tuple(p) for p in b}
    assert (forward == 0.0) == same_set


@st.composite
def segmentations(draw) -> Segmentation:
    n = draw(st.integers(0, 50))
    m = draw(st.integers(0, 5))
    points = draw(arrays(np.float32, (n, 3), elements=st.floats(-1, 1, width=32)))
    instance = draw(arrays(np.int64, n, elements=st.integers(-1, m - 1)))
    instance_category = draw(arrays(np.int64, m, elements=st.integers(0, len(CATEGORIES) - 1)))
    category = np.where(instance >= 0, instance_category[np.maximum(instance, 0)] if m else -1, -1)
    score = draw(arrays(np.float64, m, elements=st.floats(0, 1)))
    return Segmentation(points, instance, category, instance_category, score.astype(np.float32).astype(np.float64))


@FAST
@given(segmentations())
def test_a_written_segmentation_reads_back_the_same(tmp_path_factory, segmentation):
    folder = tmp_path_factory.mktemp("seg")
    save_segmentation(folder, segmentation)
    back = load_segmentation(folder, len(CATEGORIES))
    for name in ("points", "instance", "category", "instance_category", "instance_score"):
        assert np.array_equal(getattr(back, name), getattr(segmentation, name)), name


@st.composite
def mask_sets(draw) -> ViewMaskSet:
    views, h, w = draw(st.integers(1, 3)), draw(st.integers(1, 6)), draw(st.integers(1, 6))
    per_view = draw(st.lists(st.integers(0, 3), min_size=views, max_size=views))
    view = np.repeat(np.arange(views), per_view)
    labels = np.full((views, h, w), -1, dtype=np.int64)
    offset = 0
    for k, count in enumerate(per_view):
        if count:
            labels[k] = draw(arrays(np.int64, (h, w), elements=st.integers(-1, count - 1)))
            labels[k][labels[k] >= 0] += offset
        offset += count
    m = len(view)
    category = draw(arrays(np.int64, m, elements=st.integers(0, len(CATEGORIES) - 1)))
    score = draw(arrays(np.float32, m, elements=st.floats(0, 1, width=32)))
    return ViewMaskSet(labels, view, category, score.astype(np.float64))


@FAST
@given(mask_sets())
def test_written_view_masks_read_back_the_same(tmp_path_factory, masks):
    folder = tmp_path_factory.mktemp("masks")
    save_view_masks(folder, masks)
    back = load_view_masks(folder, masks.labels.shape, len(CATEGORIES))
    for name in ("labels", "view", "category", "score"):
        assert np.array_equal(getattr(back, name), getattr(masks, name)), name


@FAST
@given(mask_sets(), st.data())
def test_damaged_view_masks_are_refused_in_one_line_or_read(tmp_path_factory, masks, data):
    """A byte of the file changed, or the file cut short: the reader gives the masks or one
    ClutterShapeError, never another exception."""
    folder = tmp_path_factory.mktemp("damaged")
    path = save_view_masks(folder, masks)
    raw = bytearray(path.read_bytes())
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        raw[data.draw(st.integers(0, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
    path.write_bytes(bytes(raw))
    try:
        load_view_masks(folder, masks.labels.shape, len(CATEGORIES))
    except ClutterShapeError as error:
        assert "\n" not in str(error) and "view_masks.npz" in str(error)


@FAST
@given(st.binary(max_size=200))
def test_any_bytes_as_json_read_or_refuse_in_one_line(tmp_path_factory, payload):
    path = Path(tmp_path_factory.mktemp("json")) / "scene_camera.json"
    path.write_bytes(payload)
    try:
        load_json(path)
    except ClutterShapeError as error:
        assert "\n" not in str(error) and str(path) in str(error)


def test_a_zip_that_is_not_an_archive_of_arrays_is_refused(tmp_path):
    path = tmp_path / "segmentation.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points.npy", b"not an array")
    try:
        load_segmentation(tmp_path)
    except ClutterShapeError as error:
        assert "segmentation.npz" in str(error)
    else:
        raise AssertionError("a broken archive was read")
