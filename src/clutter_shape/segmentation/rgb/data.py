"""Views as the 2D network sees them: half-resolution RGB (+ depth) and instance labels."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from clutter_shape.dataset.reader import ViewData, load_scene
from clutter_shape.objects.categories import category_id
from clutter_shape.segmentation.rgb.config import ImageNetConfig

DEPTH_CENTRE, DEPTH_SPREAD = 0.65, 0.2
"""Depth enters the network as (depth - 0.65 m) / 0.2 m: the rig sees the pile from 0.5-0.9 m."""


@dataclass(frozen=True, eq=False)
class ViewImage:
    """One view at the network's resolution."""

    rgb: np.ndarray
    """(h, w, 3) uint8."""
    depth: np.ndarray
    """(h, w) float16 metres, 0 = no measurement."""
    labels: np.ndarray | None = None
    """(h, w) int16 scene instance per pixel, -1 = none (training only)."""
    categories: dict[int, int] | None = None
    """Category id of each scene instance (training only)."""


def resize_view(view: ViewData, config: ImageNetConfig) -> tuple[np.ndarray, np.ndarray]:
    """RGB (area-averaged) and depth (nearest, so edges stay sharp) at the network's size."""
    size = (config.width, config.height)
    rgb = np.asarray(Image.fromarray(view.rgb).resize(size, Image.BOX))
    step_y, step_x = view.camera.height // config.height, view.camera.width // config.width
    if view.camera.height == config.height * step_y and view.camera.width == config.width * step_x:
        depth = view.depth[::step_y, ::step_x]
    else:
        depth = np.asarray(Image.fromarray(view.depth.astype(np.float32)).resize(size, Image.NEAREST))
    return rgb, depth.astype(np.float16)


def view_image(view: ViewData, config: ImageNetConfig, categories: dict[int, int] | None = None) -> ViewImage:
    rgb, depth = resize_view(view, config)
    if categories is None:
        return ViewImage(rgb, depth)
    size = (config.width, config.height)
    labels = np.asarray(Image.fromarray(view.labels.astype(np.int32)).resize(size, Image.NEAREST)).astype(np.int16)
    return ViewImage(rgb, depth, labels, categories)


def scene_view_images(scene_dir: Path, config: ImageNetConfig) -> list[ViewImage]:
    """Every view of a simulated scene with its labels (for training and validation)."""
    scene = load_scene(scene_dir)
    categories = {o.inst_id: category_id(o.category) for o in scene.objects or []}
    return [view_image(view, config, categories) for view in scene.views]


def load_view_images(
    scene_dirs: list[Path], config: ImageNetConfig, progress: bool, threads: int = 2
) -> list[ViewImage]:
    with ThreadPoolExecutor(max_workers=threads) as pool:
        jobs = pool.map(lambda d: scene_view_images(d, config), scene_dirs)
        per_scene = list(tqdm(jobs, total=len(scene_dirs), desc="views", unit="scene", disable=not progress))
    return [view for views in per_scene for view in views]


def network_input(views: list[ViewImage], config: ImageNetConfig) -> torch.Tensor:
    """(B, 3 or 4, h, w) float32 normalised input."""
    rgb = torch.from_numpy(np.stack([v.rgb for v in views])).permute(0, 3, 1, 2).float()
    channels = [(rgb / 255.0 - 0.5) / 0.25]
    if config.use_depth:
        depth = torch.from_numpy(np.stack([v.depth for v in views]).astype(np.float32)).unsqueeze(1)
        channels.append(torch.where(depth > 0, (depth - DEPTH_CENTRE) / DEPTH_SPREAD, torch.zeros_like(depth)))
    return torch.cat(channels, dim=1)
