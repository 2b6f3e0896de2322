"""Segmentation AP on hand-built cases, checked against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from clutter_shape.evaluation.segmentation_ap import (
    SceneInstances,
    SegmentationAPConfig,
    average_precision,
    category_blind,
    iou_matrix,
    segmentation_ap,
)

NAMES = ("box", "can", "mug")


def scene(gt, gt_category, pred, pred_category, pred_score):
    return SceneInstances(
        gt_instance=np.asarray(gt),
        gt_category=gt_category,
        pred_instance=np.asarray(pred),
        pred_category=np.asarray(pred_category, dtype=np.int64),
        pred_score=np.asarray(pred_score, dtype=np.float64),
    )


# Two instances of 100 points each: instance 0 a box, instance 1 a can.
GT = np.repeat([0, 1], 100)
GT_CAT = {0: 0, 1: 1}


def test_perfect_prediction_scores_100_percent():
    result = segmentation_ap([scene(GT, GT_CAT, GT, [0, 1], [0.9, 0.8])], NAMES)
    assert (result.mAP, result.AP25, result.AP50) == (1.0, 1.0, 1.0)
    assert set(result.per_category) == {"box", "can"}  # no mug in the ground truth: not averaged


def test_empty_prediction_scores_zero():
    result = segmentation_ap([scene(GT, GT_CAT, np.full(200, -1), [], [])], NAMES)
    assert (result.mAP, result.AP25, result.AP50) == (0.0, 0.0, 0.0)


def test_swapped_categories_score_zero():
    result = segmentation_ap([scene(GT, GT_CAT, GT, [1, 0], [0.9, 0.8])], NAMES)
    assert result.mAP == 0.0 and result.AP50 == 0.0


def test_a_duplicate_is_a_false_positive():
    """Box A split into two predictions: the second one is a duplicate of a matched box."""
    gt = np.repeat([0, 1], 100)
    split = np.concatenate([np.zeros(60, int), np.ones(40, int), np.full(100, 2)])
    config = SegmentationAPConfig(thresholds=(0.3,))
    duplicated = segmentation_ap([scene(gt, {0: 0, 1: 0}, split, [0, 0, 0], [0.9, 0.8, 0.7])], NAMES, config)
    # Ranked: TP (recall .5, precision 1), FP (A is taken), TP (recall 1, precision 2/3).
    assert duplicated.mAP == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)
    single = np.where(split == 1, -1, np.where(split == 2, 1, split))
    assert segmentation_ap([scene(gt, {0: 0, 1: 0}, single, [0, 0], [0.9, 0.7])], NAMES, config).mAP == 1.0


def test_small_ground_truth_is_ignored_with_its_match():
    gt = np.concatenate([np.zeros(100, int), np.ones(40, int)])  # instance 1: 40 points < 50
    gt_cat = {0: 0, 1: 0}
    only_big = segmentation_ap(
        [scene(gt, gt_cat, np.concatenate([np.zeros(100, int), np.full(40, -1)]), [0], [0.9])], NAMES
    )
    both = segmentation_ap([scene(gt, gt_cat, gt, [0, 0], [0.5, 0.9])], NAMES)
    assert only_big.mAP == 1.0  # missing the tiny one costs nothing
    assert both.mAP == 1.0  # finding it is neither a true nor a false positive


def test_score_order_matters():
    gt = np.concatenate([np.zeros(100, int), np.full(100, -1)])
    pred = np.repeat([0, 1], 100)  # prediction 0 is right, prediction 1 covers background only
    right_first = segmentation_ap([scene(gt, {0: 0}, pred, [0, 0], [0.9, 0.1])], NAMES)
    wrong_first = segmentation_ap([scene(gt, {0: 0}, pred, [0, 0], [0.1, 0.9])], NAMES)
    assert right_first.mAP == 1.0
    assert wrong_first.mAP == pytest.approx(0.5)


def test_iou_thresholds_grade_partial_masks():
    gt = np.zeros(100, int)
    pred = np.where(np.arange(100) < 70, 0, -1)  # IoU 0.7
    result = segmentation_ap([scene(gt, {0: 0}, pred, [0], [1.0])], NAMES)
    assert result.AP25 == 1.0 and result.AP50 == 1.0
    assert result.mAP == pytest.approx(5 / 10)  # t = 0.50 ... 0.70 pass, 0.75 ... 0.95 fail


def test_ranking_spans_scenes():
    a = scene(GT, GT_CAT, GT, [0, 1], [0.9, 0.9])
    b = scene(GT, GT_CAT, np.full(200, 0), [0], [0.95])  # one blob over both: IoU 0.5 with the box
    result = segmentation_ap([a, b], NAMES, SegmentationAPConfig(thresholds=(0.6,)))
    # box ranking: b's blob (FP at 0.6) then a's box (TP); 2 positives -> precision 0.5 at recall 0.5
    assert result.per_category["box"][0.6] == pytest.approx(0.25)


def test_iou_matrix_and_average_precision_by_hand():
    iou, size = iou_matrix(np.array([0, 0, 1, -1]), np.array([0, 1, 1, 1]), 2, 2)
    assert np.allclose(iou, [[1 / 2, 1 / 4], [0.0, 1 / 3]]) and size.tolist() == [1, 3]
    assert average_precision(np.array([1, 0, 1, 0]), 2) == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert average_precision(np.array([]), 3) == 0.0
    with pytest.raises(ValueError):
        average_precision(np.array([1]), 0)


def test_an_ignored_instance_never_takes_a_counted_match():
    """A prediction overlapping a counted (200 points) and an ignored (45 points) box
    matches the counted one even where the ignored one has the higher IoU."""
    gt = np.concatenate([np.zeros(200, int), np.ones(45, int), np.full(100, -1)])
    pred = np.concatenate(
        [np.r_[np.zeros(66, int), np.full(134, -1)], np.zeros(45, int), np.zeros(15, int), np.full(85, -1)]
    )
    s = scene(gt, {0: 0, 1: 0}, pred, [0], [0.9])
    result = segmentation_ap([s], NAMES, SegmentationAPConfig(thresholds=(0.3,)))
    assert result.AP25 == 1.0


def test_category_blind_scores_the_masks_whatever_their_category():
    """Perfect masks with the categories swapped: no AP by category, full AP category-blind."""
    swapped = scene(GT, GT_CAT, GT, [1, 0], [0.9, 0.8])
    assert segmentation_ap([swapped], NAMES).mAP == 0.0
    blind = segmentation_ap([category_blind(swapped)], ("any",))
    assert (blind.mAP, blind.AP50) == (1.0, 1.0)
    # Category-blind matching stays one-to-one: a duplicate of instance 0 is a false positive.
    duplicate = scene(GT, GT_CAT, np.where(GT == 0, 0, 1), [0, 1, 0], [0.9, 0.8, 0.95])
    assert segmentation_ap([category_blind(duplicate)], ("any",)).AP50 < 1.0
