"""The RGB branch: per-view 2D instance segmentation (Yolact-style), masks projected onto
the fused cloud, partitions merged across views (the paper's "RGB-only" method)."""
