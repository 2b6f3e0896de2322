"""The on-disk layout of a dataset (spec section 1), as path templates in one place."""

from __future__ import annotations

import os
from pathlib import Path

FORMAT = "clutter-shape/2"
"""What ``simulate`` writes: canonical frames version 2 (spec section 1)."""
FORMAT_V1 = "clutter-shape/1"
"""Frames version 1 (z the mesh's own up, x its longest horizontal extent before the
deformation): such datasets still read, but pose metrics refuse them."""
DATASET_JSON = "dataset.json"
SCENE_CAMERA = "scene_camera.json"
CAPTURE = "capture.json"
"""A capture folder's description (spec section 1b): real RGB-D frames, no ground truth."""
SCENE_GT = "scene_gt.json"
SCENE_GT_INFO = "scene_gt_info.json"
SCENE_OBJECTS = "scene_objects.json"
GT_SHAPES = "gt_shapes.npz"
RGB_DIR = "rgb"
DEPTH_DIR = "depth"
MASK_VISIB_DIR = "mask_visib"
TMP_PREFIX = ".tmp-"
"""Scenes are written under ``.tmp-<scene>-<pid>`` and renamed into place when complete."""


def scene_name(index: int) -> str:
    return f"{index:06d}"


def rgb_path(scene: Path, view_id: int, ext: str = "png") -> Path:
    return scene / RGB_DIR / f"{view_id:06d}.{ext}"


def depth_path(scene: Path, view_id: int) -> Path:
    return scene / DEPTH_DIR / f"{view_id:06d}.png"


def mask_visib_path(scene: Path, view_id: int, gt_index: int) -> Path:
    return scene / MASK_VISIB_DIR / f"{view_id:06d}_{gt_index:06d}.png"


def gt_shape_key(inst_id: int) -> str:
    return f"inst_{inst_id}"


def temp_scene_dir(split_dir: Path, index: int) -> Path:
    return split_dir / f"{TMP_PREFIX}{scene_name(index)}-{os.getpid()}"
