"""Drawing a point cloud as an image: z-buffered square splats through a pinhole camera."""

from __future__ import annotations

import numpy as np

from clutter_shape.geometry.camera import Camera


def splat_points(
    camera: Camera,
    points: np.ndarray,
    colors: np.ndarray,
    radius: int = 1,
    background: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """Render (n, 3) world points with (n, 3) uint8 colours; returns (h, w, 3) uint8.

    Each point covers a (2 radius + 1)^2 pixel square; the nearest point wins each pixel.
    Points are shaded a little by depth so that the pile's layers stay readable.
    """
    image = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
    image[:] = background
    uv, z = camera.project(points)
    ok = z > 0
    if not np.any(ok):
        return image
    uv, z, colors = uv[ok], z[ok], np.asarray(colors, dtype=np.float64)[ok]
    shade = 1.0 - 0.35 * (z - z.min()) / max(float(np.ptp(z)), 1e-9)
    colors = (colors * shade[:, None]).astype(np.uint8)
    offsets = np.arange(-radius, radius + 1)
    du, dv = (a.reshape(-1) for a in np.meshgrid(offsets, offsets))
    u = (np.rint(uv[:, 0])[:, None] + du).reshape(-1).astype(np.int64)
    v = (np.rint(uv[:, 1])[:, None] + dv).reshape(-1).astype(np.int64)
    depth = np.repeat(z, len(du))
    source = np.repeat(np.arange(len(z)), len(du))
    inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    u, v, depth, source = u[inside], v[inside], depth[inside], source[inside]
    flat = v * camera.width + u
    order = np.lexsort((depth, flat))  # per pixel, nearest first
    first = order[np.r_[True, flat[order[1:]] != flat[order[:-1]]]]
    image.reshape(-1, 3)[flat[first]] = colors[source[first]]
    return image


def label_palette(count: int) -> np.ndarray:
    """(count, 3) uint8 distinct colours (golden-ratio hues), stable for a given index."""
    hues = (np.arange(count) * 0.618033988749895) % 1.0
    h6 = hues * 6.0
    c = np.full(count, 0.85)
    x = c * (1 - np.abs(h6 % 2 - 1))
    zeros = np.zeros(count)
    sector = np.floor(h6).astype(int) % 6
    table = np.stack(
        [
            np.stack([c, x, zeros], 1),
            np.stack([x, c, zeros], 1),
            np.stack([zeros, c, x], 1),
            np.stack([zeros, x, c], 1),
            np.stack([x, zeros, c], 1),
            np.stack([c, zeros, x], 1),
        ]
    )
    rgb = table[sector, np.arange(count)] + 0.1
    return np.clip(rgb * 255, 0, 255).astype(np.uint8)
