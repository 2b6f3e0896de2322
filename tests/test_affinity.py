"""The paper's affinity losses against values computed by hand on a 4-pixel view."""

import math

import pytest
import torch

from clutter_shape.segmentation.fused.affinity import BACKGROUND, affinity_losses, ideal_affinity

# Pixels 0 and 1 show object 7, pixel 2 object 3, pixel 3 the table.
LABELS = torch.tensor([[7, 7, 3, BACKGROUND]])
AFFINITY = torch.tensor(
    [
        [0.9, 0.8, 0.1, 0.2],
        [0.7, 0.9, 0.2, 0.1],
        [0.3, 0.1, 0.8, 0.4],
        [0.2, 0.1, 0.3, 0.6],
    ],
    dtype=torch.float64,
)[None]


def logit(a: torch.Tensor) -> torch.Tensor:
    return torch.log(a / (1 - a))


def test_ideal_affinity_is_one_for_pixels_of_one_object_and_for_the_background_together():
    expected = torch.tensor([[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float32)
    assert torch.equal(ideal_affinity(LABELS)[0], expected)
    assert torch.equal(ideal_affinity(torch.tensor([[BACKGROUND, BACKGROUND]]))[0], torch.ones(2, 2))
    with pytest.raises(ValueError, match="views, pixels"):
        ideal_affinity(torch.zeros(4, dtype=torch.long))


def test_affinity_losses_equal_the_paper_equations_by_hand():
    target = ideal_affinity(LABELS).double()
    losses = affinity_losses(logit(AFFINITY), target, weight=0.5, eps=0.0)
    # c_ij = 1 at (0,0) (0,1) (1,0) (1,1) (2,2) (3,3): a = .9 .8 .7 .9 .8 .6, sum 4.7; sum of all a = 6.7
    # c_ij = 0 elsewhere: 1 - a = .9 .8 / .8 .9 / .7 .9 .6 / .8 .9 .7, sum 8.0 over 10 pairs
    positives = [0.9, 0.8, 0.7, 0.9, 0.8, 0.6]
    negatives = [0.9, 0.8, 0.8, 0.9, 0.7, 0.9, 0.6, 0.8, 0.9, 0.7]
    ce = -(sum(map(math.log, positives)) + sum(map(math.log, negatives))) / 16
    assert float(losses.ce) == pytest.approx(ce, rel=1e-9)
    assert float(losses.precision) == pytest.approx(math.log(4.7 / 6.7), rel=1e-9)
    assert float(losses.recall) == pytest.approx(math.log(4.7 / 6.0), rel=1e-9)
    assert float(losses.specificity) == pytest.approx(math.log(8.0 / 10.0), rel=1e-9)
    total = ce - 0.5 * (math.log(4.7 / 6.7) + math.log(4.7 / 6.0) + math.log(0.8))
    assert float(losses.total) == pytest.approx(total, rel=1e-9)


def test_a_perfect_affinity_has_zero_log_terms_and_the_terms_average_over_views():
    target = ideal_affinity(torch.cat([LABELS, torch.tensor([[1, 1, 1, 1]])])).double()
    perfect = torch.where(target > 0, 30.0, -30.0).double()
    losses = affinity_losses(perfect, target, weight=1.0, eps=0.0)
    assert float(losses.precision) == pytest.approx(0.0, abs=1e-9)
    assert float(losses.recall) == pytest.approx(0.0, abs=1e-9)
    assert float(losses.specificity) == pytest.approx(0.0, abs=1e-9)  # the one-object view has no negatives
    assert float(losses.ce) < 1e-9
    # two views: the hand-made one and a copy of it at a = 0.5 everywhere
    both = torch.cat([logit(AFFINITY), torch.zeros(1, 4, 4, dtype=torch.float64)])
    two = affinity_losses(both, ideal_affinity(torch.cat([LABELS, LABELS])).double(), weight=1.0, eps=0.0)
    assert float(two.recall) == pytest.approx((math.log(4.7 / 6) + math.log(0.5)) / 2, rel=1e-9)
    assert float(two.precision) == pytest.approx((math.log(4.7 / 6.7) + math.log(3 / 8)) / 2, rel=1e-9)


def test_the_losses_pull_the_affinity_towards_the_target():
    target = ideal_affinity(LABELS).double()
    logits = torch.zeros(1, 4, 4, dtype=torch.float64, requires_grad=True)
    affinity_losses(logits, target, weight=1.0).total.backward()
    assert bool((logits.grad[target > 0] < 0).all()) and bool((logits.grad[target == 0] > 0).all())
    with pytest.raises(ValueError, match="views, N, N"):
        affinity_losses(torch.zeros(1, 4, 3), torch.zeros(1, 4, 3), weight=1.0)
