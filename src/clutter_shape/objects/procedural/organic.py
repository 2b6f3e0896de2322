"""Produce: fruit (perturbed ellipsoids), pear (bent two-lobe revolve), banana (faceted sweep).

Organic shapes get low-frequency radial noise from the seed: a sum of a few plane
waves over the unit direction, so bumps are a few centimetres wide, like real fruit,
and a displaced sphere stays star-shaped (never self-intersecting).
"""

from __future__ import annotations

import numpy as np
import trimesh
from manifold3d import Manifold

from clutter_shape.objects.procedural.geometry import planar_frames, revolve, to_manifold, tube, union

_SPHERE = trimesh.creation.icosphere(subdivisions=4)
_SPHERE_VERTICES = np.asarray(_SPHERE.vertices, dtype=np.float64)
_SPHERE_FACES = np.asarray(_SPHERE.faces, dtype=np.int64)


def radial_noise(directions: np.ndarray, rng: np.random.Generator, terms: int = 5) -> np.ndarray:
    """Smooth noise in [-1, 1] over unit directions: random plane waves of low frequency."""
    waves = rng.normal(size=(terms, 3))
    waves *= rng.uniform(1.0, 3.0, size=(terms, 1)) / np.linalg.norm(waves, axis=1, keepdims=True)
    phases = rng.uniform(0.0, 2 * np.pi, size=terms)
    weights = rng.uniform(0.5, 1.0, size=terms)
    weights /= weights.sum()
    return np.cos(directions @ waves.T + phases) @ weights


def make_fruit(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """An ellipsoid (x radius ``radius``, y and z scaled by the aspects) with radial
    noise, optional pointed ends along x (``tip``: lemons) and stem/blossom dimples on z."""
    d = _SPHERE_VERTICES
    r = 1.0 + p["noise"] * radial_noise(d, rng)
    r *= 1.0 + p["tip"] * np.abs(d[:, 0]) ** 8
    points = d * r[:, None] * p["radius"] * np.array([1.0, p["aspect_y"], p["aspect_z"]])
    width = p["dimple_width"]
    for pole, depth in ((1.0, p["dimple_depth"]), (-1.0, 0.4 * p["dimple_depth"])):
        angle = np.arccos(np.clip(pole * d[:, 2], -1.0, 1.0))
        points -= (depth * np.exp(-((angle / width) ** 2)))[:, None] * d
    return to_manifold(points, _SPHERE_FACES), None


def make_pear(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """A pear lying on its side: a big bottom lobe and an elongated top lobe blended by a
    p-norm, revolved, turned so the axis runs along +x (narrow end at +x), bent towards
    +y by ``bend`` (lateral offset of the top, relative to the length), with noise and
    a short stem."""
    length = p["length"]
    rb = min(p["radius"], length / 2.4)
    rt = p["top_ratio"] * rb
    s = np.linspace(0.0, 1.0, 48)
    z = 0.5 * length * (1.0 - np.cos(np.pi * s))
    r1 = rb * np.sqrt(np.clip(1.0 - ((z - rb) / rb) ** 2, 0.0, None))
    half = 0.5 * (length - rb)
    r2 = rt * np.sqrt(np.clip(1.0 - ((z - (length - half)) / half) ** 2, 0.0, None))
    r = (r1**3 + r2**3) ** (1.0 / 3.0)
    body = revolve(r, z, segments=48).rotate((0.0, 90.0, 0.0))  # axis z -> +x
    stem_len = p["stem_length"]
    if stem_len > 0.002:
        t = np.linspace(0.0, 1.0, 6)
        centres = np.column_stack([length - 0.004 + (stem_len + 0.004) * t, np.zeros_like(t), 0.15 * stem_len * t**2])
        normals, binormals = planar_frames(centres, np.array([0.0, 1.0, 0.0]))
        phi = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
        stem = tube(centres, normals, binormals, 0.0015 * np.column_stack([np.cos(phi), np.sin(phi)]))
        body = union(body, stem)
    noise = p["noise"]
    bend = p["bend"]
    centre = np.array([0.5 * length, 0.0, 0.0])
    waves = rng.normal(size=(5, 3)), rng.uniform(0.0, 2 * np.pi, size=5), rng.uniform(0.5, 1.0, size=5)

    def warp(points: np.ndarray) -> np.ndarray:
        points = np.array(points, dtype=np.float64)
        rel = points - centre
        direction = rel / np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-9)
        w, phase, weight = waves
        w = w * (2.0 / np.linalg.norm(w, axis=1, keepdims=True))
        bump = np.cos(direction @ w.T + phase) @ (weight / weight.sum())
        # Noise scales the distance from the axis only, so the ends stay on the axis.
        points[:, 1:] *= (1.0 + noise * bump)[:, None]
        t = np.clip(points[:, 0] / length, 0.0, None)
        points[:, 1] += bend * length * t**2
        return points

    return body.warp_batch(warp), None


def make_banana(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """A banana lying flat: a polygonal (5-7 sides) cross-section swept along a circular
    arc in the x-y plane, chord along x, thickest in the middle, tapering to a blunt
    tip at one end and a thin stem at the other (-x); ``flatten`` squeezes it in z.

    The ends bend towards -y, so the convex back faces +y as the canonical ``arc`` rule
    (``objects.canonical``) has it; of the two frames that leaves (stem at +x or -x, up or
    down), stem at -x lies closest to the YCB banana (a scaled chamfer distance of about 26
    against 41 mm^2 over the training instances)."""
    length, angle, radius = p["length"], p["curvature"], p["radius"]
    rho = length / angle
    phi = np.linspace(-0.5 * angle, 0.5 * angle, 40)
    arc = np.column_stack([-rho * np.sin(phi), -rho * (1.0 - np.cos(phi)), np.zeros_like(phi)])
    tangent = np.array([-np.cos(phi[-1]), -np.sin(phi[-1]), 0.0])
    stem_t = np.linspace(0.0, 1.0, 6)[1:]
    stem = arc[-1] + p["stem_length"] * stem_t[:, None] * tangent
    centres = np.concatenate([arc, stem])
    s = np.linspace(0.0, 1.0, len(arc))
    taper = p["taper"]
    r_body = radius * (taper + (1.0 - taper) * np.sin(np.pi * s) ** 0.6)
    r_stem = np.full(len(stem), 0.3 * radius)
    r_body[-1] = max(r_body[-1], r_stem[0])
    scale = np.concatenate([r_body, r_stem])
    sides = round(p["sides"])
    alpha = np.linspace(0.0, 2 * np.pi, sides, endpoint=False) + rng.uniform(0.0, 2 * np.pi / sides)
    unit = np.column_stack([np.cos(alpha), p["flatten"] * np.sin(alpha)])
    normals, binormals = planar_frames(centres, np.array([0.0, 0.0, 1.0]))
    return tube(centres, normals, binormals, scale[:, None, None] * unit[None]), None
