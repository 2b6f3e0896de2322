"""Rendering the rig's views with PyBullet's TinyRenderer (CPU, no display needed).

TinyRenderer samples pixel (u, v) at x_ndc = 2u/w - 1, y_ndc = 1 - 2(v + 1)/h. The
projection matrix below is built for exactly that convention, so pixel (u, v) of every
image sees the OpenCV ray K^-1 [u, v, 1] of the recorded intrinsics (no half-pixel
shift: the usual +0.5 centre would put points about 1 mm off at 0.5 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clutter_shape.bullet import pybullet as pb
from clutter_shape.geometry.camera import Camera

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Light:
    """TinyRenderer lighting of one scene."""

    direction: tuple[float, float, float] = (0.3, 0.2, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05


@dataclass(frozen=True, eq=False)
class RenderedView:
    rgb: np.ndarray
    """(h, w, 3) uint8."""
    depth: np.ndarray
    """(h, w) float64 metres along the optical axis; 0 where nothing was hit."""
    body: np.ndarray
    """(h, w) int64 PyBullet body id per pixel, -1 for background."""


def gl_view_matrix(camera: Camera) -> list[float]:
    """PyBullet (column-major) view matrix of an OpenCV camera."""
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = camera.R_w2c, camera.t_w2c
    return (_CV_TO_GL @ w2c).T.reshape(-1).tolist()


def gl_projection_matrix(
    K: np.ndarray, width: int, height: int, near: float, far: float, u0: int = 0, v0: int = 0
) -> list[float]:
    """PyBullet (column-major) projection for intrinsics ``K`` and TinyRenderer's pixel rule.

    ``(u0, v0)`` is the top-left pixel of a ``width`` x ``height`` crop of the full image:
    crop pixel (u, v) then samples the same ray as full-image pixel (u0 + u, v0 + v).
    """
    fx, fy, skew, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2] - u0, K[1, 2] - v0
    proj = np.zeros((4, 4))
    proj[0, 0] = 2 * fx / width
    proj[0, 1] = -2 * skew / width
    proj[0, 2] = 1 - 2 * cx / width
    proj[1, 1] = 2 * fy / height
    proj[1, 2] = 2 * (cy + 1) / height - 1
    proj[2, 2] = -(far + near) / (far - near)
    proj[2, 3] = -2 * far * near / (far - near)
    proj[3, 2] = -1.0
    return proj.T.reshape(-1).tolist()


def buffer_to_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric depth (metres) from an OpenGL depth buffer in [0, 1]; 0 where nothing was hit."""
    buffer = np.asarray(buffer, dtype=np.float64)
    depth = far * near / (far - (far - near) * buffer)
    depth[buffer >= 1.0] = 0.0
    return depth


def render(
    client: int,
    camera: Camera,
    near: float,
    far: float,
    light: Light,
    crop: tuple[int, int, int, int] | None = None,
) -> RenderedView:
    """Render one view, or the crop (u0, v0, width, height) of it."""
    u0, v0, width, height = crop if crop is not None else (0, 0, camera.width, camera.height)
    _, _, rgba, depth_buffer, segmentation = pb.getCameraImage(
        width,
        height,
        viewMatrix=gl_view_matrix(camera),
        projectionMatrix=gl_projection_matrix(camera.K, width, height, near, far, u0, v0),
        lightDirection=list(light.direction),
        lightAmbientCoeff=light.ambient,
        lightDiffuseCoeff=light.diffuse,
        lightSpecularCoeff=light.specular,
        shadow=0,
        renderer=pb.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
    depth = buffer_to_depth(np.asarray(depth_buffer).reshape(height, width), near, far)
    body = np.asarray(segmentation, dtype=np.int64).reshape(height, width)
    return RenderedView(rgb=np.ascontiguousarray(rgba[..., :3]), depth=depth, body=body)


CANVAS_MARGIN = 1.0
"""Silhouettes are rendered on the image grown by this many image sizes on every side
(BOP's 3x canvas), so that the parts of a truncated object outside the image count."""


def projected_box(camera: Camera, points_world: np.ndarray, near: float) -> tuple[int, int, int, int] | None:
    """Integer pixel box (u0, v0, u1, v1), end exclusive, around projected points with a
    2-pixel pad, clipped to the enlarged canvas; None if nothing lands on it. Points
    closer than ``near`` make the box the whole canvas (their projection is unbounded)."""
    margin_u, margin_v = int(CANVAS_MARGIN * camera.width), int(CANVAS_MARGIN * camera.height)
    lo_u, lo_v, hi_u, hi_v = -margin_u, -margin_v, camera.width + margin_u, camera.height + margin_v
    uv, z = camera.project(points_world)
    if np.any(z <= near):
        return lo_u, lo_v, hi_u, hi_v
    pad = 2
    u0 = max(int(np.floor(uv[:, 0].min())) - pad, lo_u)
    v0 = max(int(np.floor(uv[:, 1].min())) - pad, lo_v)
    u1 = min(int(np.ceil(uv[:, 0].max())) + pad + 1, hi_u)
    v1 = min(int(np.ceil(uv[:, 1].max())) + pad + 1, hi_v)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, v0, u1, v1


@dataclass(frozen=True, eq=False)
class Silhouette:
    """An instance rendered alone: ``mask`` covers pixels (u0.., v0..) of the canvas,
    whose coordinates may lie outside the image."""

    u0: int
    v0: int
    mask: np.ndarray
    """(h, w) bool."""

    def inside(self, width: int, height: int) -> np.ndarray:
        """The silhouette as an image-sized (height, width) bool mask (truncated parts dropped)."""
        out = np.zeros((height, width), dtype=bool)
        h, w = self.mask.shape
        u0, v0 = max(self.u0, 0), max(self.v0, 0)
        u1, v1 = min(self.u0 + w, width), min(self.v0 + h, height)
        if u0 < u1 and v0 < v1:
            out[v0:v1, u0:u1] = self.mask[v0 - self.v0 : v1 - self.v0, u0 - self.u0 : u1 - self.u0]
        return out


def bbox_of_mask(mask: np.ndarray, u0: int = 0, v0: int = 0) -> list[int]:
    """BOP box [x, y, w, h] of a bool mask whose pixel (0, 0) is (u0, v0); w = x_max - x_min
    as in bop_toolkit's ``calc_2d_bbox``; [-1, -1, -1, -1] for an empty mask."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    x0, y0 = int(xs.min()), int(ys.min())
    return [x0 + u0, y0 + v0, int(xs.max()) - x0, int(ys.max()) - y0]


def gt_info_entry(silhouette: Silhouette, visible: np.ndarray, valid_depth: np.ndarray) -> dict:
    """BOP scene_gt_info fields of one instance in one view.

    Parameters
    ----------
    silhouette : the instance rendered alone (on the enlarged canvas).
    visible : (h, w) bool its visible mask in the scene image.
    valid_depth : (h, w) bool pixels with a depth measurement.
    """
    height, width = visible.shape
    count_all = int(silhouette.mask.sum())
    count_visib = int(visible.sum())
    return {
        "bbox_obj": bbox_of_mask(silhouette.mask, silhouette.u0, silhouette.v0),
        "bbox_visib": bbox_of_mask(visible),
        "px_count_all": count_all,
        "px_count_valid": int((silhouette.inside(width, height) & valid_depth).sum()),
        "px_count_visib": count_visib,
        "visib_fract": min(count_visib / count_all, 1.0) if count_all else 0.0,
    }
