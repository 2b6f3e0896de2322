"""Revolved convex-ish objects: cans, bottles (round or detergent-style) and markers.

Profiles are closed polygons in the (radius, height) half-plane, revolved about z by
manifold3d. Detergent bottles extrude a superellipse footprint instead, grow a hull
shoulder up to an off-centre neck and get a handle hole by boolean difference.
"""

from __future__ import annotations

import numpy as np
from manifold3d import CrossSection, Manifold

from clutter_shape.objects.procedural.geometry import box, difference, hull, revolve, superellipse, union


def make_can(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """A cylinder with recessed ends and optional rims (0: none, 1: top, 2: top and bottom).

    A rim is a short band of the full radius; the body between rims is inset by
    ``rim_inset``, and each end is recessed by ``recess`` inside the rim ring.
    """
    radius, height = p["radius"], p["height"]
    rims = round(p["rims"])
    rim_h = min(p["rim_height"], 0.15 * height)
    body_r = radius - p["rim_inset"] if rims else radius
    ring = min(0.003, 0.2 * radius)
    recess = min(p["recess"], 0.2 * height)
    bottom_rim, top_rim = rims == 2, rims >= 1
    r: list[float] = [0.0, radius - ring, radius - ring]
    z: list[float] = [recess, recess, 0.0]
    if bottom_rim:
        r += [radius, radius, body_r]
        z += [0.0, rim_h, rim_h + 0.5 * (radius - body_r)]
    else:
        r += [body_r]
        z += [0.0]
    if top_rim:
        top = height - rim_h
        r += [body_r, radius, radius]
        z += [top - 0.5 * (radius - body_r), top, height]
    else:
        r += [body_r]
        z += [height]
    r += [radius - ring, radius - ring, 0.0]
    z += [height, height - recess, height - recess]
    return revolve(np.array(r), np.array(z)), None


def _round_profile(p: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """Body, cosine shoulder, neck and cap of a round bottle as a (radius, height) polygon."""
    rb, hb, hs = p["body_radius"], p["body_height"], p["shoulder_height"]
    rn = min(p["neck_radius"], 0.7 * rb)
    hn, hc = p["neck_height"], p["cap_height"]
    rc = rn + p["cap_flare"]
    foot = min(0.004, 0.1 * rb)
    t = np.linspace(0.0, 1.0, 16)
    shoulder_r = rn + (rb - rn) * 0.5 * (1.0 + np.cos(np.pi * t))
    r = np.concatenate([[0.0, rb - foot, rb], shoulder_r, [rn, rc, rc, rc - 0.001, 0.0]])
    top_neck = hb + hs + hn
    z = np.concatenate(
        [[0.0, 0.0, foot], hb + hs * t, [top_neck, top_neck, top_neck + hc - 0.001, top_neck + hc, top_neck + hc]]
    )
    return r, z


def make_bottle(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """A round bottle (revolved, then squeezed in y by ``depth_ratio``) or, with ``flat``,
    a detergent bottle: superellipse body, hull shoulder, neck towards -x and, with
    ``handle``, a hole through the upper body near +x that leaves a grip bar."""
    depth_ratio = p["depth_ratio"]
    if round(p["flat"]) == 0:
        return revolve(*_round_profile(p)).scale((1.0, depth_ratio, 1.0)), None
    a = p["body_radius"]
    b = a * depth_ratio
    hb, hs, hn, hc = p["body_height"], p["shoulder_height"], p["neck_height"], p["cap_height"]
    rn = min(p["neck_radius"], 0.6 * b)
    offset = min(p["neck_offset"] * a, a - rn - 0.004)
    footprint = superellipse(a, b, p["squareness"])
    # Body and shoulder in one convex hull (a superellipse with exponent >= 2 is convex):
    # no boolean, so no coplanar side faces. The collar at the top is 15 % wider than the
    # neck so the neck's cylinder never runs along a hull edge.
    angles = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
    collar = 1.15 * rn * np.column_stack([np.cos(angles), np.sin(angles)]) + [-offset, 0.0]
    n_foot, n_collar = len(footprint), len(collar)
    body = hull(
        np.concatenate(
            [
                np.column_stack([footprint, np.zeros(n_foot)]),
                np.column_stack([footprint, np.full(n_foot, hb)]),
                np.column_stack([collar, np.full(n_collar, hb + hs)]),
            ]
        )
    )
    rc = rn + p["cap_flare"]
    r = np.array([0.0, rn, rn, rc, rc, rc - 0.001, 0.0])
    z0 = hb + hs - 0.002
    z = np.array([z0, z0, z0 + hn, z0 + hn, z0 + hn + hc - 0.001, z0 + hn + hc, z0 + hn + hc])
    neck = revolve(r, z).translate((-offset, 0.0, 0.0))
    solid = union(body, neck)
    if round(p["handle"]) == 1:
        width = p["handle_width"]
        x_hi = a - p["handle_bar"]
        x_lo = x_hi - width
        z_hi = hb - 0.01
        z_lo = max(z_hi - p["handle_length"], 0.35 * hb)
        if x_lo > -0.5 * a and z_hi - z_lo > width:
            # A slot with round ends, through the whole depth (along y).
            slot = CrossSection.batch_hull(
                [
                    CrossSection.circle(0.5 * width, 24).translate((0.5 * (x_lo + x_hi), z_lo + 0.5 * width)),
                    CrossSection.circle(0.5 * width, 24).translate((0.5 * (x_lo + x_hi), z_hi - 0.5 * width)),
                ]
            )
            hole = Manifold.extrude(slot, 4 * b).translate((0.0, 0.0, -2 * b)).rotate((90.0, 0.0, 0.0))
            solid = difference(solid, hole)
    return solid, None


def make_marker(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """A pen-like cylinder standing on z: tapered tip at the bottom, a slightly wider cap
    on top with a chamfered end and, with ``clip``, a clip slab along +x."""
    r, length = p["radius"], p["length"]
    tip = min(p["tip_length"], 0.25 * length)
    rt = r * p["tip_ratio"]
    cap_len = p["cap_ratio"] * length
    rc = r + p["cap_step"]
    cap_z = length - cap_len
    chamfer = 0.3 * rc
    rr = np.array([0.0, rt, r, r, rc, rc, rc - chamfer, 0.0])
    zz = np.array([0.0, 0.0, tip, cap_z, cap_z, length - chamfer, length, length])
    solid = revolve(rr, zz, segments=32)
    if round(p["clip"]) == 1:
        thick = p["clip_thickness"]
        clip_len = p["clip_ratio"] * cap_len
        half_w = min(0.0025, 0.4 * r)
        top = length - chamfer - 0.001
        clip = box((rc - 0.001, -half_w, top - clip_len), (rc + thick, half_w, top))
        solid = union(solid, clip)
    return solid, None
