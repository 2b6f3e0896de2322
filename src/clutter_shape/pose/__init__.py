"""Category-level 9-DoF pose of every segmented instance, from its observed points alone.

A point network (``network``) regresses each observed point's coordinates in the instance's
canonical frame (NOCS-style, in metres); a rigid Umeyama fit inside RANSAC (``rigid_fit``)
turns those correspondences into the pose; the losses and metrics take each category's
symmetry group into account (``symmetry``). See docs/pose.md.
"""
