"""The paper's method ("Ours" in Table II): the point cloud's per-point features carried
into every view and a Context-Prior pixel affinity fused into the 2D network's features."""
