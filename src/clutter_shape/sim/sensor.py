"""Sensor models: what a real RGB-D camera does to the renderer's exact images.

``ideal`` returns the rendered images untouched (exact depth, the ground-truth tests'
setting). ``kinect`` models a structured-light sensor of the PrimeSense / Kinect-v1
class, the intrinsics the rig already uses:

- **Axial noise** (along the ray), from Nguyen, Izadi and Lovell, "Modeling Kinect
  Sensor Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012, eq. 4:
  ``sigma_z = 1.2 mm + 1.9 mm (z - 0.4 m)^2 / m^2 + 0.1 mm / sqrt(z / m) * theta^2 / (pi/2 - theta)^2``
  with ``theta`` the angle between the ray and the surface normal (the last term is the
  rise at grazing angles; the paper fits it for theta up to 60-70 degrees, so theta is
  clipped where the term would explode).
- **Lateral noise**, same paper, eq. 3: ``sigma_L = 0.8 px + 0.035 px theta / (pi/2 - theta)``.
  Each pixel reads the depth of a neighbour displaced by that much, which roughens
  depth edges the way real ones are.
- **Depth edges**: a pixel next to a jump of more than ``edge_jump`` often reads
  nothing, and sometimes a mix of the near and the far depth (a flying pixel).
- **Missing depth** at grazing angles (dropout ramps up between ``grazing_start_deg``
  and ``grazing_end_deg``), on thin structures (parts of an object narrower than the
  stereo-matching window: pixels that a morphological opening of the object's mask
  removes), and in random holes.
- **Quantisation** in disparity: the sensor measures disparity in 1/8 pixel with a
  focal length times baseline of 580 px * 75 mm (Khoshelham and Oude Elberink,
  "Accuracy and Resolution of Kinect Depth Data for Indoor Mapping Applications",
  Sensors 2012), so the depth step grows as 2.87 mm (z / 1 m)^2.
- **Colour**: exposure, white balance, a slight blur and signal-dependent noise.

Masks and every ground-truth file stay exact: the sensor touches the RGB and depth
images only. All randomness comes from the generator passed in, which the simulator
draws from a stream of its own, so ``ideal`` scenes stay what they were.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
from scipy import ndimage

from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.camera import Camera

SensorKind = Literal["ideal", "kinect"]
SENSOR_KINDS: tuple[str, ...] = ("ideal", "kinect")


@dataclass(frozen=True)
class DepthNoiseConfig:
    """The depth side of the ``kinect`` model (metres, pixels, degrees)."""

    axial_base: float = 0.0012
    """Nguyen et al. 2012: sigma_z at 0.4 m, facing the sensor."""
    axial_quadratic: float = 0.0019
    """Nguyen et al. 2012: growth of sigma_z with the squared distance from ``axial_offset`` (m per m^2)."""
    axial_offset: float = 0.4
    axial_angle: float = 0.0001
    """Nguyen et al. 2012: the grazing-angle term, m * sqrt(m)."""
    max_noise_angle_deg: float = 75.0
    """theta is clipped here in the noise terms (the fits stop near 70 degrees)."""
    lateral_base_px: float = 0.8
    """Nguyen et al. 2012: sigma_L facing the sensor, pixels."""
    lateral_angle_px: float = 0.035
    edge_jump: float = 0.02
    """A neighbour farther than this along the ray makes a depth edge."""
    edge_dropout: float = 0.4
    """Share of the edge pixels that read nothing: a structured-light sensor mostly loses
    depth at object borders, where the projected pattern breaks up."""
    flying_fraction: float = 0.1
    """Share of the edge pixels that read a mix of the near and far depth (flying pixels,
    rarer on structured-light sensors than on time-of-flight ones)."""
    grazing_start_deg: float = 70.0
    """Incidence angle where depth starts to go missing..."""
    grazing_end_deg: float = 85.0
    """... and where none is left."""
    thin_radius_px: int = 2
    """Parts of an object thinner than about 2 * radius + 1 pixels lose their depth."""
    thin_dropout: float = 0.8
    """Probability that a thin-structure pixel reads nothing."""
    holes_per_view: float = 4.0
    """Mean number of random holes per view (Poisson)."""
    hole_radius_px: tuple[float, float] = (2.0, 8.0)
    focal_baseline: float = 580.0 * 0.075
    """Focal length (px) times projector-camera baseline (m) of the disparity measurement:
    the infrared camera's own focal length (about 580 px), not that of the registered
    640x480 image the rig records (525 px)."""
    disparity_step_px: float = 1.0 / 8.0
    """Sub-pixel resolution of the disparity: the depth quantisation step."""

    def axial_sigma(self, depth: np.ndarray, angle: np.ndarray | float = 0.0) -> np.ndarray:
        """(...) sigma_z in metres at ``depth`` (m) and incidence ``angle`` (rad), the Nguyen model."""
        depth = np.asarray(depth, dtype=np.float64)
        theta = np.minimum(np.asarray(angle, dtype=np.float64), np.deg2rad(self.max_noise_angle_deg))
        grazing = self.axial_angle / np.sqrt(np.maximum(depth, 1e-6)) * theta**2 / (np.pi / 2 - theta) ** 2
        return self.axial_base + self.axial_quadratic * (depth - self.axial_offset) ** 2 + grazing

    def lateral_sigma(self, angle: np.ndarray | float = 0.0) -> np.ndarray:
        """(...) sigma_L in pixels at incidence ``angle`` (rad)."""
        theta = np.minimum(np.asarray(angle, dtype=np.float64), np.deg2rad(self.max_noise_angle_deg))
        return self.lateral_base_px + self.lateral_angle_px * theta / (np.pi / 2 - theta)

    def quantisation_step(self, depth: np.ndarray | float) -> np.ndarray:
        """(...) depth step (m) of one disparity step at ``depth`` (m): z^2 * step / (f b)."""
        return np.asarray(depth, dtype=np.float64) ** 2 * self.disparity_step_px / self.focal_baseline

    def quantise(self, depth: np.ndarray) -> np.ndarray:
        """Round depth (m, 0 = none) to the nearest representable disparity."""
        out = np.zeros_like(depth, dtype=np.float64)
        valid = depth > 0
        disparity = self.focal_baseline / depth[valid] / self.disparity_step_px
        out[valid] = self.focal_baseline / (np.maximum(np.rint(disparity), 1.0) * self.disparity_step_px)
        return out


@dataclass(frozen=True)
class ColourNoiseConfig:
    """The colour side of the ``kinect`` model (8-bit intensities)."""

    exposure_sigma: float = 0.15
    """Log-normal spread of the exposure gain per view."""
    white_balance_sigma: float = 0.05
    """Log-normal spread of each channel's gain per view."""
    blur_sigma_px: tuple[float, float] = (0.3, 0.8)
    read_noise: float = 1.5
    """Intensity-independent noise, 8-bit units."""
    shot_noise: float = 0.25
    """Noise variance per unit of intensity (8-bit units): sigma^2 = read^2 + shot * I."""


@dataclass(frozen=True)
class SensorConfig:
    """Which sensor model ``simulate`` applies, with its parameters (recorded in dataset.json)."""

    kind: SensorKind = "kinect"
    depth: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    colour: ColourNoiseConfig = field(default_factory=ColourNoiseConfig)

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            raise ClutterShapeError(f"--sensor must be one of {', '.join(SENSOR_KINDS)}, got {self.kind!r}")

    def to_json(self) -> dict:
        """``ideal`` records only its kind: it has no parameters."""
        return {"kind": self.kind} if self.kind == "ideal" else asdict(self)


def _one_sided_slope(depth: np.ndarray, axis: int) -> np.ndarray:
    """d depth / d pixel along ``axis``, from the neighbour on the same surface: of the
    forward and backward differences the smaller in size, where that neighbour has depth
    (a central difference would straddle every depth edge and read it as grazing). NaN
    where neither neighbour has depth."""
    valid = depth > 0
    diff = np.diff(depth, axis=axis)
    both = np.diff(valid.astype(np.int8), axis=axis) == 0
    diff = np.where(both & np.take(valid, range(1, depth.shape[axis]), axis=axis), diff, np.nan)
    pad = [(0, 0), (0, 0)]
    pad[axis] = (1, 0)
    backward = np.pad(diff, pad, constant_values=np.nan)
    pad[axis] = (0, 1)
    forward = np.pad(diff, pad, constant_values=np.nan)
    pick_forward = np.isnan(backward) | (np.abs(forward) < np.abs(backward))
    return np.where(pick_forward, forward, backward)


def incidence_angle(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """(h, w) float32 angle (rad) between each pixel's ray and the surface normal, from exact depth.

    With z(u, v) the depth, a = dz/du, b = dz/dv and the ray r = ((u - cx)/fx, (v - cy)/fy, 1),
    the surface normal is n = (-a fx, -b fy, a fx x + b fy y + z) and cos(theta) =
    z / (|n| |r|): no back-projected point images are needed. The slopes are one-sided
    (:func:`_one_sided_slope`); pixels without depth, or without a neighbour on their
    surface, get pi / 2.
    """
    depth = np.asarray(depth, dtype=np.float32)
    height, width = depth.shape
    fx, fy, cx, cy = (np.float32(v) for v in (camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]))
    x = (np.arange(width, dtype=np.float32) - cx) / fx
    y = (np.arange(height, dtype=np.float32)[:, None] - cy) / fy
    a = _one_sided_slope(depth, axis=1) * fx
    b = _one_sided_slope(depth, axis=0) * fy
    normal_z = a * x + b * y + depth
    length = np.sqrt(a * a + b * b + normal_z * normal_z) * np.sqrt(x * x + y * y + 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = depth / length
    angle = np.arccos(np.clip(np.nan_to_num(cosine, nan=0.0), 0.0, 1.0))
    angle[depth <= 0] = np.pi / 2
    return angle.astype(np.float32)


def _depth_edges(depth: np.ndarray, jump: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h, w) bool edge pixels, with the nearest and farthest valid depth of each 3x3 window."""
    big = np.where(depth > 0, depth, np.inf)
    near = ndimage.minimum_filter(big, size=3, mode="nearest")
    far = ndimage.maximum_filter(np.where(depth > 0, depth, -np.inf), size=3, mode="nearest")
    edges = (depth > 0) & np.isfinite(near) & np.isfinite(far) & (far - near > jump)
    return edges, near, far


def thin_structure(body: np.ndarray, radius: int) -> np.ndarray:
    """(h, w) bool pixels of an object (body >= 0) that an opening of its own mask by a
    (2 radius + 1)^2 square removes: parts narrower than the stereo-matching window."""
    if radius <= 0:
        return np.zeros(body.shape, dtype=bool)
    size = 2 * radius + 1
    label = body.astype(np.int64) + 1  # background 0
    low = ndimage.minimum_filter(label, size=size, mode="nearest")
    high = ndimage.maximum_filter(label, size=size, mode="nearest")
    core = np.where((low == high) & (label > 0), label, 0)
    opened = ndimage.maximum_filter(core, size=size, mode="nearest")
    return (label > 0) & (opened != label)


def _random_holes(shape: tuple[int, int], config: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    height, width = shape
    holes = np.zeros(shape, dtype=bool)
    for _ in range(int(rng.poisson(config.holes_per_view))):
        cu, cv = rng.uniform(0, width), rng.uniform(0, height)
        ru, rv = rng.uniform(*config.hole_radius_px, size=2)
        u0, u1 = int(max(cu - ru, 0)), int(min(cu + ru + 1, width))
        v0, v1 = int(max(cv - rv, 0)), int(min(cv + rv + 1, height))
        if u0 >= u1 or v0 >= v1:
            continue
        u, v = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
        holes[v0:v1, u0:u1] |= ((u - cu) / ru) ** 2 + ((v - cv) / rv) ** 2 <= 1.0
    return holes


def kinect_depth(
    depth: np.ndarray, body: np.ndarray, camera: Camera, config: DepthNoiseConfig, rng: np.random.Generator
) -> np.ndarray:
    """(h, w) float64 measured depth (m, 0 = none) from exact depth and the body-id image."""
    angle = incidence_angle(depth, camera)
    height, width = depth.shape
    # Lateral noise: read a displaced neighbour (edges get ragged, flat parts barely change).
    sigma_l = config.lateral_sigma(np.where(depth > 0, angle, 0.0)).astype(np.float32)
    uu = np.arange(width, dtype=np.float32)
    vv = np.arange(height, dtype=np.float32)[:, None]
    shift_u = rng.standard_normal(depth.shape, dtype=np.float32) * sigma_l
    shift_v = rng.standard_normal(depth.shape, dtype=np.float32) * sigma_l
    src_u = np.clip(np.rint(uu + shift_u), 0, width - 1).astype(np.intp)
    src_v = np.clip(np.rint(vv + shift_v), 0, height - 1).astype(np.intp)
    out = depth[src_v, src_u]
    out_angle = angle[src_v, src_u]
    # Depth edges: mostly lost, sometimes a mix of the near and far side (flying pixels).
    edges, near, far = _depth_edges(out, config.edge_jump)
    draw = rng.random(depth.shape, dtype=np.float32)
    flying = edges & (draw < config.flying_fraction)
    edge_lost = edges & ~flying & (draw < config.flying_fraction + config.edge_dropout)
    mix = rng.random(int(flying.sum()), dtype=np.float32)
    out[flying] = mix * near[flying] + (1.0 - mix) * far[flying]
    # Axial noise.
    valid = out > 0
    out[valid] += rng.standard_normal(int(valid.sum()), dtype=np.float32) * config.axial_sigma(
        out[valid], out_angle[valid]
    )
    # Missing depth: grazing angles, thin structures, random holes.
    start, end = np.deg2rad(config.grazing_start_deg), np.deg2rad(config.grazing_end_deg)
    drop_grazing = np.clip((out_angle - start) / (end - start), 0.0, 1.0)
    missing = rng.random(depth.shape, dtype=np.float32) < drop_grazing
    thin = thin_structure(body, config.thin_radius_px)
    missing |= thin & (rng.random(depth.shape, dtype=np.float32) < config.thin_dropout)
    missing |= edge_lost | _random_holes(depth.shape, config, rng)
    out[missing | (out <= 0)] = 0.0
    return config.quantise(out)


def kinect_colour(rgb: np.ndarray, config: ColourNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """(h, w, 3) uint8 colour with exposure, white balance, blur and noise."""
    image = rgb.astype(np.float32)
    gain = np.exp(rng.normal() * config.exposure_sigma + rng.normal(size=3) * config.white_balance_sigma)
    image *= gain.astype(np.float32)
    sigma = rng.uniform(*config.blur_sigma_px)
    image = ndimage.gaussian_filter(image, sigma=(sigma, sigma, 0.0), mode="nearest")
    noise_sigma = np.sqrt(np.float32(config.read_noise**2) + np.float32(config.shot_noise) * np.clip(image, 0.0, 255.0))
    image += rng.standard_normal(image.shape, dtype=np.float32) * noise_sigma
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def apply_sensor(
    rgb: np.ndarray,
    depth: np.ndarray,
    body: np.ndarray,
    camera: Camera,
    config: SensorConfig,
    rng: np.random.Generator | None,
) -> tuple[np.ndarray, np.ndarray]:
    """What the sensor measures of one rendered view.

    Parameters
    ----------
    rgb : (h, w, 3) uint8 rendered colour.
    depth : (h, w) float64 exact depth along the optical axis, metres; 0 = nothing hit.
    body : (h, w) int body id per pixel, -1 for background (for thin-structure dropout).
    camera : the view's camera (intrinsics for the incidence angles).
    config : the sensor model; ``ideal`` returns the inputs as they are.
    rng : the sensor's random stream (unused by ``ideal``).

    Returns
    -------
    (rgb uint8 (h, w, 3), depth float64 (h, w) metres, 0 = no measurement).
    """
    if config.kind == "ideal":
        return rgb, depth
    if rng is None:
        raise ValueError("the kinect sensor model needs a random generator")
    return kinect_colour(rgb, config.colour, rng), kinect_depth(depth, body, camera, config.depth, rng)
