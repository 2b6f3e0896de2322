"""The camera rig: one overhead camera and four side cameras around the workspace.

All cameras look at one point above the workspace centre. The side cameras sit evenly
spaced on a circle in one horizontal plane, as in the paper. Defaults are the intrinsics
of a PrimeSense / Kinect-v1 class RGB-D sensor at 640x480 (fx = fy = 525 px), the
values most RGB-D datasets and ROS drivers ship with.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from clutter_shape.geometry.camera import Camera, look_at


@dataclass(frozen=True)
class RigConfig:
    """Geometry and sensor model of the five-camera rig (metres, pixels)."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    overhead_height: float = 0.75
    """Height of the overhead camera above the table, looking straight down."""
    side_radius: float = 0.65
    """Horizontal distance of the side cameras from the workspace centre."""
    side_height: float = 0.45
    """Height of the plane the side cameras sit in."""
    side_count: int = 4
    side_azimuth_deg: float = 0.0
    """Azimuth of the first side camera; the others follow every 360/side_count degrees."""
    target: tuple[float, float, float] = (0.0, 0.0, 0.05)
    """The point every camera looks at."""
    near: float = 0.05
    """Renderer clip distances; depth beyond ``far`` reads as 0 (no measurement)."""
    far: float = 3.0
    depth_scale: float = 0.1
    """BOP depth scale: depth in mm = stored uint16 value * depth_scale."""

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict:
        data = asdict(self)
        data["target"] = list(self.target)
        return data


def build_cameras(config: RigConfig) -> list[Camera]:
    """The rig's cameras, view 0 overhead and views 1..side_count around the workspace."""
    target = np.asarray(config.target, dtype=np.float64)
    poses = [look_at(np.array([target[0], target[1], config.overhead_height]), target, up=np.array([0.0, 1.0, 0.0]))]
    for k in range(config.side_count):
        azimuth = np.deg2rad(config.side_azimuth_deg + 360.0 * k / config.side_count)
        eye = np.array(
            [
                target[0] + config.side_radius * np.cos(azimuth),
                target[1] + config.side_radius * np.sin(azimuth),
                config.side_height,
            ]
        )
        poses.append(look_at(eye, target))
    return [Camera(config.K, rot, trans, config.width, config.height) for rot, trans in poses]
