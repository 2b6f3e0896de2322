"""Instance segmentation of the fused cloud.

``point``: a SoftGroup-style point network (``pointnet``: backbone and heads,
``grouping``: soft per-category grouping of shifted points, ``train``: training).
"""
