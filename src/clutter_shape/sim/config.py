"""Typed configuration of the clutter simulator: one place per default.

``SimulationConfig`` is stored in ``dataset.json`` (``simulation``; the rig also as
``rig``), so every dataset records the settings that made it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from clutter_shape.geometry.pointcloud import WORKSPACE_SIZE
from clutter_shape.objects.deformation import DeformationConfig
from clutter_shape.sim.rig import RigConfig
from clutter_shape.sim.sensor import SensorConfig


@dataclass(frozen=True)
class WorkspaceConfig:
    """The walled area objects are dropped into; the table top is z = 0."""

    size: tuple[float, float] = WORKSPACE_SIZE
    """Inner size (x, y) of the walls, centred on the origin, metres."""
    wall_height: float = 0.3
    wall_thickness: float = 0.02
    spawn_margin: float = 0.1
    """Drop points keep this distance from the walls: objects land within +-0.1 m of the
    centre and pile up (dense clutter, heavy occlusion) instead of spreading out."""
    max_objects: int = 30
    """The most objects a scene may ask for: beyond about 30 YCB objects the pile
    overtops the walls and the side cameras see mostly the top layer."""


@dataclass(frozen=True)
class PhysicsConfig:
    """PyBullet settings for dropping and settling the pile."""

    time_step: float = 1.0 / 240.0
    gravity: float = 9.81
    solver_iterations: int = 20
    """Enough for resting piles; PyBullet's default 50 costs 30% more per step."""
    lateral_friction: float = 0.6
    rolling_friction: float = 0.003
    """Rolling and spinning friction stop round fruit from rolling for ever."""
    spinning_friction: float = 0.003
    restitution: float = 0.0
    density: float = 400.0
    """kg/m^3 over the collision pieces' volume: a mass scale for packaged goods."""
    mass_range: tuple[float, float] = (0.02, 1.0)
    drop_interval_steps: int = 24
    """Steps between two drops: the pile builds up while objects fall."""
    drop_clearance: float = 0.03
    """Gap between a new object's lowest point and the top of the pile so far."""
    rest_speed: float = 0.01
    """An object is at rest when no point of it moves faster than this (m/s): linear
    speed plus angular speed times its bounding radius."""
    rest_check_every: int = 20
    max_settle_steps: int = 1200
    """Cap on each settling phase (walls up, then walls removed): 5 s of simulated time."""


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that decides what a simulated scene looks like."""

    rig: RigConfig = field(default_factory=RigConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    deformation: DeformationConfig = field(default_factory=DeformationConfig)
    gt_shape_points: int = 8192
    """Points sampled uniformly on each complete instance surface for gt_shapes.npz
    (spec: >= 4096); 8192 keep the sample spacing near 2 mm on a soup can."""
    colour_range: tuple[float, float] = (0.1, 0.95)
    """Untextured instances get an RGB colour drawn uniformly per channel from here."""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    """What the cameras measure: ``kinect`` noise (the default for new datasets) or the
    exact ``ideal`` images. Masks and ground truth are exact either way."""

    def to_json(self) -> dict:
        """Every setting except the rig, which dataset.json stores on its own (``rig``)."""
        data = asdict(self)
        del data["rig"]
        data["sensor"] = self.sensor.to_json()
        return data
