"""Settings of the affinity fusion (``segment --method fused``)."""

from __future__ import annotations

from dataclasses import dataclass

CONTEXTS = ("points", "image")
"""What the prior map learns the affinity from: the 2D features with the point features
carried into the view (the paper's method), or the 2D features alone (Context Prior without
points, the ablation that isolates the point cloud's gain)."""


@dataclass(frozen=True)
class FusionConfig:
    """The fused network's context layer (``fused.prior.ContextPrior``) and its affinity loss."""

    context: str = "points"
    """One of ``CONTEXTS``."""
    point_features: int = 32
    """Width of the point network's per-point embedding carried into the views (its
    ``NetworkConfig.embedding``)."""
    width: int = 64
    """Channels of the aggregated features the prior map is computed from and gathers."""
    kernel: int = 11
    """Context Prior's aggregation kernel (k x 1 then 1 x k): 11 cells span 176 pixels of a
    480 x 640 view, a large object's width."""
    affinity_weight: float = 1.0
    """Weight of L_seg (the affinity's loss) beside the 2D network's own losses."""
    lam: float = 1.0
    """The paper's lambda in L_seg = L_ce - lambda (L_p + L_r + L_s); Context Prior uses 1."""

    def __post_init__(self) -> None:
        if self.context not in CONTEXTS:
            raise ValueError(f"fusion context must be one of {', '.join(CONTEXTS)}, not {self.context!r}")
