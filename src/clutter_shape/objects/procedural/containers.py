"""Open containers (mug, bowl, cup): revolved walls, hollow inside, with convex pieces.

A container is an outer solid of revolution minus a cavity that starts at the bottom
thickness and leaves through the top, so the opening is exact and the walls have the
requested thickness (measured along the wall normal, not horizontally). A mug's handle
is swept along a D-shaped path that starts inside the cavity; the same difference trims
it, so it merges with the wall without poking into the inside.

PyBullet needs convex pieces for these shapes. Because the structure is known, the
pieces are built directly instead of running V-HACD: a bottom disk, the wall cut into
angular wedges (and into height bands where the profile curves, so no hull bridges
the inside of a bowl), and the handle as a chain of hulls of short tube segments.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
from manifold3d import Manifold

from clutter_shape.objects.procedural.geometry import difference, planar_frames, revolve, tube, union

Profile = Callable[[np.ndarray], np.ndarray]

WEDGES = 16
"""Angular wall segments: the inner chord of a wedge cuts at most R (1 - cos(pi/16)),
2 % of the radius, into the cavity."""
BAND_TOLERANCE = 0.0012
"""Largest distance (m) of a wall profile from the chord of its band: where a profile
curves (a bowl), the wall is cut into several height bands so hulls stay close to it."""


def _slope(profile: Profile, z: np.ndarray) -> np.ndarray:
    h = 1e-5
    return (profile(z + h) - profile(z - h)) / (2 * h)


def _bands(z: np.ndarray, outer: np.ndarray, inner: np.ndarray) -> list[tuple[int, int]]:
    """Greedy split of the wall samples into index ranges whose profiles stay within
    BAND_TOLERANCE of their chords."""

    def flat(i0: int, i1: int) -> bool:
        for radius in (outer, inner):
            p0, p1 = np.array([radius[i0], z[i0]]), np.array([radius[i1], z[i1]])
            d = p1 - p0
            pts = np.column_stack([radius[i0 : i1 + 1], z[i0 : i1 + 1]]) - p0
            dist = np.abs(pts[:, 0] * d[1] - pts[:, 1] * d[0]) / max(np.linalg.norm(d), 1e-12)
            if dist.max() > BAND_TOLERANCE:
                return False
        return True

    bands, start = [], 0
    while start < len(z) - 1:
        end = start + 1
        while end + 1 < len(z) and flat(start, end + 1):
            end += 1
        bands.append((start, end))
        start = end
    return bands


def _ring(radius: np.ndarray, z: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Points (radius_i cos a, radius_i sin a, z_i) for every sample i and angle a."""
    return np.stack(
        [
            radius[:, None] * np.cos(angles)[None],
            radius[:, None] * np.sin(angles)[None],
            np.broadcast_to(z[:, None], (len(z), len(angles))),
        ],
        axis=-1,
    ).reshape(-1, 3)


def container(
    outer: Profile, base: Profile, height: float, wall: float, bottom: float
) -> tuple[Manifold, Manifold, list[np.ndarray], Profile]:
    """Outer solid, cavity solid and convex pieces of a revolved open container.

    Parameters
    ----------
    outer : outer radius as a function of height (may include a rim bulge).
    base : the radius the inner surface follows at a distance ``wall``.
    height, wall, bottom : total height, wall thickness, bottom thickness (m).

    Returns the outer solid, the cavity (to subtract), the pieces and the inner radius
    function.
    """

    def inner(z: np.ndarray) -> np.ndarray:
        return np.maximum(base(z) - wall * np.sqrt(1.0 + _slope(base, z) ** 2), 0.002)

    z_out = np.linspace(0.0, height, 48)
    r_out = outer(z_out)
    outer_solid = revolve(np.concatenate([[0.0], r_out, [0.0]]), np.concatenate([[0.0], z_out, [height]]))
    z_in = np.linspace(bottom, height, 40)
    r_in = inner(z_in)
    top = height + 0.02
    cavity = revolve(np.concatenate([[0.0], r_in, [r_in[-1], 0.0]]), np.concatenate([[bottom], z_in, [top, top]]))

    pieces = []
    circle = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
    z_bottom = np.linspace(0.0, bottom, 4)
    pieces.append(_ring(outer(z_bottom), z_bottom, circle))
    r_wall = outer(z_in)
    edges = np.linspace(0.0, 2 * np.pi, WEDGES + 1)
    for i0, i1 in _bands(z_in, r_wall, r_in):
        zs = z_in[i0 : i1 + 1]
        for a0, a1 in itertools.pairwise(edges):
            angles = np.array([a0, 0.5 * (a0 + a1), a1])
            pieces.append(
                np.concatenate([_ring(r_wall[i0 : i1 + 1], zs, angles), _ring(r_in[i0 : i1 + 1], zs, angles[[0, 2]])])
            )
    return outer_solid, cavity, pieces, inner


def _rim_bulge(base: Profile, height: float, size: float) -> Profile:
    """``base`` plus a rolled rim of ``size`` at the top."""
    if size <= 0:
        return base
    width = 1.5 * size + 0.0005

    def outer(z: np.ndarray) -> np.ndarray:
        return base(z) + size * np.exp(-(((height - z) / width) ** 2))

    return outer


def make_cup(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, list[np.ndarray]]:
    """A stackable tapered cup: straight conical wall, thin, with a rolled rim."""
    top, height = p["radius"], p["height"]
    foot = top * p["base_ratio"]

    def base(z: np.ndarray) -> np.ndarray:
        return foot + (top - foot) * np.asarray(z) / height

    outer_solid, cavity, pieces, _ = container(_rim_bulge(base, height, p["rim"]), base, height, p["wall"], p["bottom"])
    return difference(outer_solid, cavity), pieces


def make_bowl(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, list[np.ndarray]]:
    """A bowl: flat base, wall rising as (z / H)^roundness (round when small, conical
    towards 1), optional lip; ``oval`` < 1 squeezes it in y (x stays the long axis)."""
    rim, height = p["radius"], p["height"]
    foot = rim * p["base_ratio"]
    power = p["roundness"]

    def base(z: np.ndarray) -> np.ndarray:
        return foot + (rim - foot) * (np.clip(np.asarray(z), 0.0, None) / height) ** power

    wall = p["wall"]
    outer_solid, cavity, pieces, _ = container(_rim_bulge(base, height, p["lip"]), base, height, wall, 1.2 * wall)
    squeeze = np.array([1.0, p["oval"], 1.0])
    solid = difference(outer_solid, cavity).scale(tuple(squeeze))
    return solid, [piece * squeeze for piece in pieces]


def make_mug(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, list[np.ndarray]]:
    """A mug: straight (profile 0), tapered (1, wider at the top) or bellied (2) body,
    open and hollow, with a D-shaped handle on +x."""
    radius, height, style = p["radius"], p["height"], round(p["profile"])
    taper, belly = p["taper"], p["belly"]

    def base(z: np.ndarray) -> np.ndarray:
        t = np.asarray(z) / height
        if style == 1:
            return radius * (1.0 + taper * (t - 0.5))
        if style == 2:
            return radius * (1.0 - 0.6 * belly + belly * np.sin(np.pi * t))
        return np.full_like(t, radius, dtype=np.float64)

    wall = p["wall"]
    outer_solid, cavity, pieces, inner = container(base, base, height, wall, p["bottom"])

    reach = p["handle_reach"]
    thick = min(p["handle_thickness"], 0.45 * reach)
    width = p["handle_width"]
    half = min(0.5 * p["handle_height"] * height, 0.5 * height - 0.5 * thick - 0.003)
    centre = 0.5 * height
    theta = np.linspace(0.0, np.pi, 33)
    exponent = 2.0 / 2.5  # superellipse path: a D, rounder than an ellipse at its ends
    z_arc = centre + half * np.sign(np.cos(theta)) * np.abs(np.cos(theta)) ** exponent
    x_arc = base(z_arc) + reach * np.abs(np.sin(theta)) ** exponent
    z_top, z_bot = z_arc[0], z_arc[-1]
    lead_in = np.linspace(0.5 * radius, base(np.array([z_top]))[0], 4)[:-1]
    lead_out = np.linspace(base(np.array([z_bot]))[0], 0.5 * radius, 4)[1:]
    centres = np.concatenate(
        [
            np.column_stack([lead_in, np.zeros(3), np.full(3, z_top)]),
            np.column_stack([x_arc, np.zeros_like(x_arc), z_arc]),
            np.column_stack([lead_out, np.zeros(3), np.full(3, z_bot)]),
        ]
    )
    normals, binormals = planar_frames(centres, np.array([0.0, 1.0, 0.0]))
    phi = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    section = np.column_stack([0.5 * thick * np.cos(phi), 0.5 * width * np.sin(phi)])
    handle = tube(centres, normals, binormals, section)
    solid = difference(union(outer_solid, handle), cavity)

    rings = (
        centres[:, None, :]
        + section[None, :, 0:1] * normals[:, None, :]
        + section[None, :, 1:2] * binormals[:, None, :]
    )
    outside = np.flatnonzero(centres[:, 0] >= inner(centres[:, 2]) + 0.5 * wall)
    first, last = outside.min(), outside.max()
    for start in range(first, last, 3):
        pieces.append(rings[start : min(start + 4, last + 1)].reshape(-1, 3))
    return solid, pieces
