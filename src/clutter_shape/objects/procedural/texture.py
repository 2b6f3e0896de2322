"""One texture generator for every category, and the UV layout that goes with it.

Colour must never name a category (the RGB branch would learn "yellow = banana"), so
the generator takes no category at all: a texture is a function of its seed only.
The pattern is periodic in u with period one tile; the image holds two tiles side by
side, so u in [0, 1) of a surface maps to the left half and the vertices of faces that
cross the seam are duplicated with u + 1, into the right half. No face then spans more
than a fraction of the image and no triangle smears the whole texture across the seam.
"""

from __future__ import annotations

import colorsys

import numpy as np
from PIL import Image

TILE = 256
"""Side of one periodic tile in pixels; the image is 2 * TILE wide and TILE high."""


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    """An RGB colour in [0, 1]: hue uniform, saturation and value varied."""
    hue = rng.uniform(0.0, 1.0)
    saturation = rng.uniform(0.05, 1.0)
    value = rng.uniform(0.25, 1.0)
    return np.array(colorsys.hsv_to_rgb(hue, saturation, value))


def make_texture(rng: np.random.Generator, tile: int = TILE) -> Image.Image:
    """A random, u-periodic texture image (RGB, 2 * tile wide, tile high).

    A base colour, then a random mix of horizontal label bands, stripes, printed
    patches (rectangles and blobs with noise) and rows of text-like dashes, each in a
    random colour. Horizontal distances are taken modulo the tile width so every
    element wraps around the seam.
    """
    y, x = np.mgrid[0:tile, 0:tile].astype(np.float64) / tile  # y: v (height), x: u (angle)
    image = np.broadcast_to(_random_colour(rng), (tile, tile, 3)).copy()

    def wrapped(dx: np.ndarray) -> np.ndarray:
        return (dx + 0.5) % 1.0 - 0.5

    def paint(mask: np.ndarray, colour: np.ndarray) -> None:
        image[mask] = colour

    for _ in range(rng.integers(0, 3)):  # label bands
        lo = rng.uniform(0.0, 0.9)
        paint((y >= lo) & (y < lo + rng.uniform(0.05, 0.45)), _random_colour(rng))
    if rng.uniform() < 0.5:  # stripes: vertical, horizontal or diagonal (integer slope keeps them periodic)
        period = rng.integers(4, 16)
        slope = rng.integers(-2, 3)
        phase = (x * period + slope * y * period) % 1.0 if rng.uniform() < 0.6 else (y * period) % 1.0
        paint(phase < rng.uniform(0.2, 0.6), _random_colour(rng))
    for _ in range(rng.integers(0, 5)):  # printed patches
        cx, cy = rng.uniform(0.0, 1.0, size=2)
        wx, wy = rng.uniform(0.04, 0.3, size=2)
        dx, dy = wrapped(x - cx) / wx, (y - cy) / wy
        if rng.uniform() < 0.5:
            mask = (np.abs(dx) < 1) & (np.abs(dy) < 1)
        else:
            angle = np.arctan2(dy, dx)
            wobble = 1.0 + 0.25 * np.sin(rng.integers(2, 6) * angle + rng.uniform(0, 2 * np.pi))
            mask = dx**2 + dy**2 < wobble**2
        paint(mask, _random_colour(rng))
    for _ in range(rng.integers(0, 3)):  # text-like dashes: rows of short marks
        colour = _random_colour(rng)
        row0 = rng.uniform(0.05, 0.8)
        pitch = rng.uniform(0.02, 0.05)
        for row in range(rng.integers(1, 5)):
            cy = row0 + row * pitch
            starts = np.sort(rng.uniform(0.0, 1.0, size=rng.integers(3, 12)))
            widths = rng.uniform(0.01, 0.06, size=len(starts))
            band = np.abs(y - cy) < 0.35 * pitch
            for start, width in zip(starts, widths, strict=True):
                paint(band & (wrapped(x - start) >= 0) & (wrapped(x - start) < width), colour)
    image += rng.normal(0.0, rng.uniform(0.0, 0.05), size=image.shape)
    pixels = (np.clip(image, 0.0, 1.0) * 255.0).round().astype(np.uint8)
    return Image.fromarray(np.concatenate([pixels, pixels], axis=1), mode="RGB")


def cylindrical_uv(vertices: np.ndarray, faces: np.ndarray, axis: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cylindrical UVs about a coordinate axis, seam handled by vertex duplication.

    u = angle around ``axis`` / 2 pi, v = normalised coordinate along it. Faces whose
    u spans more than half a turn cross the seam; their vertices with u < 0.5 are
    duplicated with u + 1. The final u is halved to address the two-tile image.

    Returns
    -------
    vertices : (n', 3) float64, the input vertices followed by the duplicates.
    faces : (m, 3) int64 re-indexed faces (same order and winding).
    uv : (n', 2) float64 in [0, 1].
    """
    others = [i for i in range(3) if i != axis]
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    rel = vertices - centre
    u = (np.arctan2(rel[:, others[1]], rel[:, others[0]]) / (2.0 * np.pi)) % 1.0
    along = vertices[:, axis]
    span = max(float(along.max() - along.min()), 1e-12)
    v = (along - along.min()) / span
    face_u = u[faces]
    crossing = (face_u.max(axis=1) - face_u.min(axis=1)) > 0.5
    low = crossing[:, None] & (face_u < 0.5)
    duplicated = np.unique(faces[low])
    new_index = np.full(len(vertices), -1, dtype=np.int64)
    new_index[duplicated] = len(vertices) + np.arange(len(duplicated))
    faces = faces.copy()
    faces[low] = new_index[faces[low]]
    vertices = np.concatenate([vertices, vertices[duplicated]])
    u = np.concatenate([u, u[duplicated] + 1.0])
    v = np.concatenate([v, v[duplicated]])
    return vertices, faces, np.column_stack([0.5 * u, v])
