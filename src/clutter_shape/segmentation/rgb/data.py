"""Views as the 2D network sees them: half-resolution RGB (+ depth) and instance labels."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.nn import functional as F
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
    focal: float
    """Focal length in pixels at this resolution (for surface normals from depth)."""
    labels: np.ndarray | None = None
    """(h, w) int16 scene instance per pixel, -1 = none (training only)."""
    categories: dict[int, int] | None = None
    """Category id of each scene instance (training only)."""
    context: np.ndarray | None = None
    """(D + 1, h / 8, w / 8) float16 point features carried into the view with their
    occupancy channel (``fused.carry.point_context``): the fused network's context input."""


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
    focal = float(view.camera.K[1, 1]) * config.height / view.camera.height
    if categories is None:
        return ViewImage(rgb, depth, focal)
    size = (config.width, config.height)
    labels = np.asarray(Image.fromarray(view.labels.astype(np.int32)).resize(size, Image.NEAREST)).astype(np.int16)
    return ViewImage(rgb, depth, focal, labels, categories)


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


def smooth_depth(depth: torch.Tensor, window: int, tolerance: float) -> torch.Tensor:
    """(B, 1, h, w) depth averaged over a window x window neighbourhood, counting only the
    measured neighbours within ``tolerance`` (m) of the centre pixel (the same surface).
    Missing pixels stay missing; window <= 1 returns the depth as it is."""
    if window <= 1:
        return depth
    radius, (h, w) = window // 2, depth.shape[-2:]
    padded = F.pad(depth, (radius, radius, radius, radius))
    total, count = torch.zeros_like(depth), torch.zeros_like(depth)
    for dy in range(window):  # shifted views: a third of the time of one unfolded tensor
        for dx in range(window):
            neighbour = padded[..., dy : dy + h, dx : dx + w]
            same = (neighbour > 0) & ((neighbour - depth).abs() < tolerance)
            total += torch.where(same, neighbour, 0.0)
            count += same
    return torch.where(depth > 0, total / count.clamp_min(1), torch.zeros_like(depth))


def depth_normals(depth: torch.Tensor, focal: torch.Tensor) -> torch.Tensor:
    """(B, 3, h, w) unit surface normals in the camera frame from (B, 1, h, w) depth (m) and
    (B,) focal lengths (px), by central differences: n ~ (-f z_u / z, -f z_v / z, 1), the
    weak-perspective form. Zero where depth or a neighbour's depth is missing. Normals make
    flat faces (boxes) and curved ones (cans, bottles) plain to the network, so categories
    of unseen instances are told by shape, not only colour."""
    padded = F.pad(depth, (1, 1, 1, 1), mode="replicate")
    dz_du = 0.5 * (padded[..., 1:-1, 2:] - padded[..., 1:-1, :-2])
    dz_dv = 0.5 * (padded[..., 2:, 1:-1] - padded[..., :-2, 1:-1])
    scale = focal.view(-1, 1, 1, 1) / depth.clamp_min(1e-3)
    slope_u, slope_v = -dz_du * scale, -dz_dv * scale
    length = torch.rsqrt(1.0 + slope_u**2 + slope_v**2)
    normal = torch.cat([slope_u * length, slope_v * length, length], dim=1)
    known = F.max_pool2d((depth <= 0).float(), 3, 1, 1) == 0
    return normal * known


def network_input(views: list[ViewImage], config: ImageNetConfig) -> torch.Tensor:
    """(B, config.input_channels, h, w) float32 normalised input: RGB, then depth, then normals."""
    rgb = torch.from_numpy(np.stack([v.rgb for v in views])).permute(0, 3, 1, 2).float()
    channels = [(rgb / 255.0 - 0.5) / 0.25]
    depth = torch.from_numpy(np.stack([v.depth for v in views]).astype(np.float32)).unsqueeze(1)
    if config.use_depth:
        channels.append(torch.where(depth > 0, (depth - DEPTH_CENTRE) / DEPTH_SPREAD, torch.zeros_like(depth)))
    if config.use_normals:
        smoothed = smooth_depth(depth, config.normal_window, config.normal_depth_tolerance)
        channels.append(depth_normals(smoothed, torch.tensor([v.focal for v in views], dtype=torch.float32)))
    return torch.cat(channels, dim=1)


def context_input(views: list[ViewImage], device: str = "cpu") -> torch.Tensor | None:
    """(B, D + 1, h / 8, w / 8) float32 context input of the fused network on ``device``, or
    None where the views carry none (the RGB branch)."""
    if views[0].context is None:
        return None
    return torch.from_numpy(np.stack([v.context for v in views]).astype(np.float32)).to(device)
