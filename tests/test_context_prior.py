"""The Context-Prior layer: the gathered context on a hand-made affinity, and a start that
leaves a trained 2D network's features as they are."""

import pytest
import torch

from clutter_shape.segmentation.fused.prior import ContextPrior, gather_context


def test_gathered_context_is_the_mean_of_ones_object_and_of_the_rest():
    # cells 0-2 show one object, 3 another; the affinity is the ideal one
    groups = torch.tensor([0, 0, 0, 1])
    affinity = (groups[:, None] == groups[None, :]).double()[None]
    value = torch.tensor([[1.0, 0.0], [2.0, 0.0], [3.0, 3.0], [10.0, -4.0]], dtype=torch.float64)[None]
    intra, inter = gather_context(affinity, value)
    assert torch.allclose(intra[0, :3], torch.tensor([2.0, 1.0], dtype=torch.float64).expand(3, 2))
    assert torch.allclose(intra[0, 3], torch.tensor([10.0, -4.0], dtype=torch.float64))
    assert torch.allclose(inter[0, :3], torch.tensor([10.0, -4.0], dtype=torch.float64).expand(3, 2))
    assert torch.allclose(inter[0, 3], torch.tensor([2.0, 1.0], dtype=torch.float64))
    # a soft affinity weighs the cells: cell 3 half in the object of cells 0-2
    soft = affinity.clone()
    soft[0, 0, 3] = 0.5
    intra, inter = gather_context(soft, value)
    assert torch.allclose(intra[0, 0], (value[0, :3].sum(0) + 0.5 * value[0, 3]) / 3.5)
    assert torch.allclose(inter[0, 0], value[0, 3])  # (1 - 0.5) * cell 3, over 0.5


def test_the_layer_starts_as_the_identity_and_gives_an_affinity_per_pair_of_cells():
    torch.manual_seed(0)
    layer = ContextPrior(c_2d=8, c_context=4, cells=(3, 5), width=6, kernel=3)
    features, context = torch.randn(2, 8, 3, 5), torch.randn(2, 4, 3, 5)
    fused, logits = layer(features, context)
    assert torch.equal(fused, features)
    assert logits.shape == (2, 15, 15)
    # the context reaches the affinity, and training can move the output away from the identity
    _, other = layer(features, torch.randn(2, 4, 3, 5))
    assert not torch.allclose(logits, other)
    (fused.sum() + logits.sum()).backward()
    assert layer.out[-1].weight.grad.abs().sum() > 0
    alone = ContextPrior(c_2d=8, c_context=0, cells=(3, 5), width=6, kernel=3)  # 2D features alone
    assert alone(features, None)[1].shape == (2, 15, 15)
    with pytest.raises(ValueError, match="cells"):
        layer(torch.randn(1, 8, 4, 5), torch.randn(1, 4, 4, 5))
