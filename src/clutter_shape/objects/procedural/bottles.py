"""Revolved convex-ish objects: cans, bottles (round, detergent-style or trigger sprayers) and markers.

Profiles are closed polygons in the (radius, height) half-plane, revolved about z by
manifold3d. Detergent bottles extrude a superellipse footprint instead, grow a hull
shoulder up to an off-centre neck and get a handle hole by boolean difference; spray
bottles put a trigger-sprayer head (hulls of a shroud, nozzle and trigger) on such a body.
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


def _flat_body(p: dict[str, float]) -> tuple[Manifold, float, float, float, float]:
    """A superellipse body and hull shoulder up to a collar around the neck at (-offset, 0):
    (solid, a, b, offset, neck radius). The body is one convex hull (a superellipse with
    exponent >= 2 is convex), so it has no coplanar side faces; the collar is 15 % wider
    than the neck so the neck's cylinder never runs along a hull edge."""
    a = p["body_radius"]
    b = a * p["depth_ratio"]
    hb, hs = p["body_height"], p["shoulder_height"]
    rn = min(p["neck_radius"], 0.6 * b)
    offset = min(p["neck_offset"] * a, a - rn - 0.004)
    footprint = superellipse(a, b, p["squareness"])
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
    return body, a, b, offset, rn


def _detergent(p: dict[str, float]) -> Manifold:
    """Flat body, capped neck towards -x and, with ``handle``, a hole through the upper body
    near +x that leaves a grip bar."""
    body, a, b, offset, rn = _flat_body(p)
    hb, hs, hn, hc = p["body_height"], p["shoulder_height"], p["neck_height"], p["cap_height"]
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
    return solid


def _sprayer(p: dict[str, float]) -> Manifold:
    """Flat body, a short neck and a trigger-sprayer head: a shroud over the neck that reaches
    ``head_length`` forward and slopes down to a square nozzle, and a trigger hanging in
    front of the neck. The head points along -x (the body's wide axis, the side of the
    neck offset) or, with ``nozzle_axis``, along -y (out of the wide face); the solid is
    then turned into the canonical frame (the footprint rule), because the head can make
    the footprint longer across the body than along it."""
    body, _, _, offset, rn = _flat_body(p)
    hb, hs, hn = p["body_height"], p["shoulder_height"], p["neck_height"]
    length, height, width = p["head_length"], p["head_height"], p["head_width"]
    z0 = hb + hs - 0.002
    neck = revolve(np.array([0.0, rn, rn, 0.0]), np.array([z0, z0, z0 + hn + 0.002, z0 + hn + 0.002]))
    top = z0 + hn
    back = 1.2 * rn
    nose = 0.55 * height  # the shroud's height at the nozzle end
    half = 0.5 * width
    # Head in its own frame: u forward (nozzle), v across, z up; the neck axis at u = v = 0.
    shroud = np.array(
        [
            [u, v, z]
            for u, zs in ((-back, (top, top + height)), (length, (top + height - nose, top + height)))
            for v in (-half, half)
            for z in zs
        ]
    )
    nozzle = np.array(
        [
            [length + 0.008, v, z]
            for v in (-0.3 * half, 0.3 * half)
            for z in (top + height - 0.6 * nose, top + height - 0.1 * nose)
        ]
    )
    head = hull(np.concatenate([shroud, nozzle]))
    trigger_u = rn + 0.004
    trigger = hull(
        np.array(
            [
                [u, v, z]
                for u, z in (
                    (trigger_u, top + 0.002),
                    (trigger_u + 0.35 * length, top + height - nose + 0.002),
                    (trigger_u + 0.006, top - p["trigger_length"]),
                    (trigger_u + 0.016, top - p["trigger_length"]),
                )
                for v in (-0.35 * half, 0.35 * half)
            ]
        )
    )
    turn = 90.0 if round(p["nozzle_axis"]) == 1 else 0.0
    head = union(head, trigger).rotate((0.0, 0.0, 180.0 + turn)).translate((-offset, 0.0, 0.0))
    return union(body, neck, head)


def make_bottle(p: dict[str, float], rng: np.random.Generator) -> tuple[Manifold, None]:
    """By ``style``: 0 a round bottle (revolved, then squeezed in y by ``depth_ratio``),
    1 a detergent bottle (``_detergent``), 2 a trigger-spray bottle (``_sprayer``)."""
    style = round(p["style"])
    if style == 0:
        return revolve(*_round_profile(p)).scale((1.0, p["depth_ratio"], 1.0)), None
    return (_detergent(p) if style == 1 else _sprayer(p)), None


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
