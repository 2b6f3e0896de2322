"""The point branch's refiner names and scores the fused method's instances.

The 2D masks, merged across views, cut the cloud into instances, but their names come from
what each view's crop looks like, and unseen instances look like nothing the 2D network has
met (the RGB branch's category-blind mAP on unseen instances is far above its mAP). The
point model's refiner (``segmentation.refine``, SoftGroup's top-down stage) looks at an
instance's whole 3D shape in its own frame and answers its category and its IoU with the
object it covers. Each instance's category becomes the argmax of

    (1 - w) * onehot(merged category) + w * refiner probabilities,

and its score that category's value times the predicted IoU, the way the point branch
scores its proposals, so whole objects outrank fragments and two objects taken as one.
``w`` = 0 keeps the merged names and scores (the paper's naming). How ``w`` was chosen:
docs/fusion.md.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from clutter_shape.dataset.predictions import Segmentation
from clutter_shape.segmentation.predict import PointSegmenter, blend_categories
from clutter_shape.segmentation.refine import score_proposals


@dataclass(frozen=True)
class RefinerNaming:
    """How the refiner's answers enter the fused method's instances."""

    weight: float = 0.6
    """``w`` above: 0 keeps the merged names and scores, 1 takes the refiner's category alone
    and scores every instance by it. Chosen on the validation scenes for the mean mAP over
    `data/val`, `data_ideal/val` and `data_unseen/val` (``benchmarks/fused_naming.py``): for
    the shipped fused model 56.30 at 0, 60.89 at 0.6, 60.76 / 60.85 / 60.65 at 0.7 / 0.8 /
    0.9 and 59.80 at 1 (docs/fusion.md). Above 0.6 the unseen instances gain and the
    exact-depth scenes lose: the refiner learnt from `kinect` clouds."""

    views: int | None = 4
    """Turned copies of each instance the refiner answers for, averaged; None: the point
    model's own count (``GroupingConfig.refiner_views``, 8 for the shipped one). Chosen on
    the same validation scenes at w = 0.6: mean mAP 60.40 / 60.54 / 61.23 / 60.89 with 1 / 2
    / 4 / 8 views (docs/fusion.md); 4 also halves the refiner's time against 8."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.weight <= 1.0:
            raise ValueError(f"the refiner's weight must lie in 0..1, not {self.weight}")
        if self.views is not None and self.views < 1:
            raise ValueError(f"the refiner needs at least one view, not {self.views}")


def refine_instances(
    segmentation: Segmentation,
    points: PointSegmenter,
    naming: RefinerNaming,
    probabilities: np.ndarray | None = None,
) -> Segmentation:
    """``segmentation`` with every instance renamed and rescored by the refiner of ``points``
    (the same masks). ``probabilities``: the point network's per-point category scores, which
    the point model's own ``semantic_weight`` blends in as its grouping does (needed when that
    weight is above 0)."""
    refiner, grouping = points.refiner, points.config.grouping
    count = len(segmentation.instance_category)
    if naming.weight == 0.0 or refiner is None or count == 0:
        return segmentation
    members = [np.flatnonzero(segmentation.instance == i) for i in range(count)]
    kept = [k for k, m in enumerate(members) if len(m)]
    refined, iou = score_proposals(
        refiner, segmentation.points, [members[k] for k in kept], points.config.refine.points, points.device,
        grouping.refiner_views if naming.views is None else naming.views,
    )  # fmt: skip
    if grouping.semantic_weight > 0.0:
        if probabilities is None:
            raise ValueError("the point model blends its per-point scores into names: pass its probabilities")
        semantic = np.stack([probabilities[members[k]].mean(axis=0) for k in kept])
        refined = blend_categories(refined, semantic, grouping.semantic_weight)
    category = segmentation.instance_category.copy()
    score = segmentation.instance_score.copy()
    merged = np.eye(refined.shape[1])[category[kept]]
    blended = (1.0 - naming.weight) * merged + naming.weight * refined
    best = blended.argmax(axis=1)
    category[kept] = best
    score[kept] = np.clip(blended[np.arange(len(kept)), best] * iou, 0.0, 1.0)
    per_point = np.where(segmentation.instance >= 0, category[np.maximum(segmentation.instance, 0)], -1)
    return replace(segmentation, category=per_point, instance_category=category, instance_score=score)
