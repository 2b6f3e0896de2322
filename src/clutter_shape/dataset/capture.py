"""Capture folders (spec section 1b): real RGB-D frames of one static scene, 1..K views.

``capture.json`` lists each view's colour image (PNG or JPEG), depth image (any unit:
``depth_scale`` millimetres per unit) and intrinsics ``cam_K``, with world-to-camera
extrinsics ``cam_R_w2c`` / ``cam_t_w2c`` (mm) where the rig is calibrated; the world frame
is then the calibration's (z up, the table at z = 0). Without extrinsics a single view is
placed by its own table: the largest plane in its depth (``geometry.plane``) is z = 0, the
camera looks down on it from +z, and the workspace is cropped to what stands on the table.
A capture has no ground truth, so ``evaluate`` refuses it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clutter_shape.dataset import layout
from clutter_shape.dataset.files import load_image, load_json
from clutter_shape.dataset.reader import SceneData, ViewData
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.camera import Camera
from clutter_shape.geometry.plane import PlaneConfig, fit_plane, table_frame

CAPTURE_FORMAT = "clutter-shape-capture/1"
MAX_DEPTH = 3.0
"""Depth (m) beyond which a pixel is background when the table plane is searched for."""


def _numbers(view: dict, key: str, count: int, where: str) -> np.ndarray:
    try:
        values = np.asarray(view[key], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError):
        raise ClutterShapeError(f"{where}: {key!r} must hold {count} numbers") from None
    if values.size != count or not np.all(np.isfinite(values)):
        raise ClutterShapeError(f"{where}: {key!r} must hold {count} finite numbers")
    return values


def _image_file(folder: Path, view: dict, key: str, where: str) -> Path:
    name = view.get(key)
    if not isinstance(name, str) or not name:
        raise ClutterShapeError(f"{where}: {key!r} must name an image file")
    path = folder / name
    if not path.is_file():
        raise ClutterShapeError(f"{where}: missing file {path}")
    return path


def camera_frame_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(n, 3) camera-frame points (m) of the valid pixels of a (h, w) depth image in metres."""
    identity = Camera(K, np.eye(3), np.zeros(3), depth.shape[1], depth.shape[0])
    points, _ = identity.backproject(np.where(depth < MAX_DEPTH, depth, 0.0))
    return points


def load_capture(path: Path, plane: PlaneConfig | None = None) -> SceneData:
    """Open a capture folder as a scene without ground truth."""
    where = path / layout.CAPTURE
    data = load_json(where)
    if not isinstance(data, dict) or data.get("format") != CAPTURE_FORMAT:
        raise ClutterShapeError(f"{where}: format must be {CAPTURE_FORMAT!r}")
    try:
        depth_scale = float(data.get("depth_scale", 1.0))
    except (TypeError, ValueError):
        raise ClutterShapeError(f"{where}: depth_scale must be a number (mm per unit)") from None
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise ClutterShapeError(f"{where}: depth_scale must be positive (mm per unit), got {depth_scale}")
    views = data.get("views")
    if not isinstance(views, list) or not views or not all(isinstance(v, dict) for v in views):
        raise ClutterShapeError(f"{where}: 'views' must list at least one view")
    calibrated = ["cam_R_w2c" in v or "cam_t_w2c" in v for v in views]
    if any(calibrated) and not all(calibrated):
        raise ClutterShapeError(f"{where}: give cam_R_w2c and cam_t_w2c for every view or for none")
    if not any(calibrated) and len(views) > 1:
        raise ClutterShapeError(
            f"{where}: {len(views)} views without extrinsics cannot be fused; give cam_R_w2c and cam_t_w2c "
            "(mm) for every view, or one view alone (its table plane then defines the world frame)"
        )
    out, workspace = [], None
    for index, view in enumerate(views):
        here = f"{where} view {index}"
        rgb_file, depth_file = _image_file(path, view, "rgb", here), _image_file(path, view, "depth", here)
        K = _numbers(view, "cam_K", 9, here).reshape(3, 3)
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ClutterShapeError(f"{here}: cam_K needs positive focal lengths")
        raw = load_image(depth_file)
        if raw.ndim != 2:
            raise ClutterShapeError(f"depth image {depth_file} must have one channel, has shape {raw.shape}")
        height, width = raw.shape
        if calibrated[index]:
            rotation = _numbers(view, "cam_R_w2c", 9, here).reshape(3, 3)
            if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-5):
                raise ClutterShapeError(f"{here}: cam_R_w2c is not a rotation")
            translation = _numbers(view, "cam_t_w2c", 3, here) / 1000.0
        else:
            points = camera_frame_points(raw.astype(np.float64) * depth_scale / 1000.0, K)
            if len(points) < 100:
                raise ClutterShapeError(f"{depth_file}: too few depth measurements to find the table")
            normal, offset, inliers = fit_plane(points, plane)
            if inliers.mean() < 0.1:
                raise ClutterShapeError(f"{depth_file}: no table plane found (its largest plane holds under 10%)")
            rotation, translation, workspace = table_frame(points, normal, offset, inliers)
            if workspace is None:
                raise ClutterShapeError(f"{depth_file}: nothing stands on the table plane found in the depth")
        camera = Camera(K, rotation, translation, width, height)
        out.append(ViewData(path, index, camera, depth_scale, rgb_file=rgb_file, depth_file=depth_file))
    if "workspace" in data:
        box = _numbers(data, "workspace", 4, str(where))
        if not (box[0] < box[1] and box[2] < box[3]):
            raise ClutterShapeError(f"{where}: workspace must be [xmin, xmax, ymin, ymax] with min < max")
        workspace = tuple(float(v) for v in box)  # type: ignore[assignment]
    return SceneData(path=path, views=out, objects=None, workspace=workspace)
