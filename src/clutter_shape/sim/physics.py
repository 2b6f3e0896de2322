"""The PyBullet world a pile is dropped into: table, removable walls, objects."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from clutter_shape.bullet import pybullet as pb
from clutter_shape.geometry.transforms import make_transform, quaternion_to_matrix
from clutter_shape.objects.instance import InstanceGeometry
from clutter_shape.sim.config import PhysicsConfig, WorkspaceConfig

TABLE_SIZE = (1.5, 1.5, 0.04)
"""The table is a static box this big (metres) whose top face is z = 0."""
TABLE_COLOUR = (0.55, 0.5, 0.45, 1.0)


@dataclass(frozen=True)
class Body:
    """A dynamic object in the world."""

    uid: int
    radius: float
    """Bounding radius about the centre of mass, metres: turns angular speed into point speed."""
    com: np.ndarray
    """(3,) centre of mass in the instance's canonical frame: PyBullet reports the pose of
    this point, so the canonical pose is recovered from it."""


def _hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Convex hull of (k, 3) points: (vertices, faces, volume, centroid of the solid)."""
    hull = ConvexHull(points)
    vertices = points[hull.vertices]
    remap = np.full(len(points), -1)
    remap[hull.vertices] = np.arange(len(hull.vertices))
    faces = remap[hull.simplices]
    # Solid centroid: the volume-weighted centroids of tetrahedra from an interior point.
    apex = vertices.mean(axis=0)
    a, b, c = (vertices[faces[:, j]] - apex for j in range(3))
    volumes = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0
    centroid = apex + ((a + b + c) / 4.0 * volumes[:, None]).sum(axis=0) / volumes.sum()
    return vertices, faces, float(hull.volume), centroid


def _mass_and_com(hulls: list[tuple], density: float, mass_range: tuple[float, float]) -> tuple[float, np.ndarray]:
    volumes = np.array([h[2] for h in hulls])
    centres = np.array([h[3] for h in hulls])
    com = (volumes[:, None] * centres).sum(axis=0) / volumes.sum()
    mass = float(np.clip(density * volumes.sum(), *mass_range))
    return mass, com


class World:
    """One PyBullet physics client (DIRECT: no window) holding a scene."""

    def __init__(self, physics: PhysicsConfig, workspace: WorkspaceConfig):
        self.physics = physics
        self.workspace = workspace
        self.client = pb.connect(pb.DIRECT)
        self._walls: list[int] = []
        self.table = -1

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def reset(self) -> None:
        """Empty the world and put the table back."""
        cid, cfg = self.client, self.physics
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -cfg.gravity, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=cfg.time_step, numSolverIterations=cfg.solver_iterations, physicsClientId=cid
        )
        half = [s / 2 for s in TABLE_SIZE]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_COLOUR, physicsClientId=cid)
        self.table = pb.createMultiBody(0, col, vis, [0, 0, -half[2]], physicsClientId=cid)
        pb.changeDynamics(self.table, -1, lateralFriction=cfg.lateral_friction, physicsClientId=cid)
        self._walls = []

    def add_walls(self) -> None:
        """Four static, invisible walls around the workspace."""
        cid, ws = self.client, self.workspace
        sx, sy = ws.size
        t, h = ws.wall_thickness, ws.wall_height
        for centre, half in (
            ((sx / 2 + t / 2, 0, h / 2), (t / 2, sy / 2 + t, h / 2)),
            ((-sx / 2 - t / 2, 0, h / 2), (t / 2, sy / 2 + t, h / 2)),
            ((0, sy / 2 + t / 2, h / 2), (sx / 2 + t, t / 2, h / 2)),
            ((0, -sy / 2 - t / 2, h / 2), (sx / 2 + t, t / 2, h / 2)),
        ):
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            self._walls.append(pb.createMultiBody(0, col, -1, centre, physicsClientId=cid))

    def remove_walls(self) -> None:
        for uid in self._walls:
            pb.removeBody(uid, physicsClientId=self.client)
        self._walls = []

    def add_object(
        self,
        geometry: InstanceGeometry,
        position: np.ndarray,
        quaternion_xyzw: np.ndarray,
        colour: tuple[float, float, float],
        texture_file: str | None = None,
    ) -> Body:
        """Add an instance with its canonical frame at ``position`` / ``quaternion_xyzw``."""
        cid, cfg = self.client, self.physics
        hulls = [_hull(piece) for piece in geometry.pieces]
        mass, com = _mass_and_com(hulls, cfg.density, cfg.mass_range)
        col = self._collision_shape(hulls)
        vis = create_visual_shape(cid, geometry, colour if texture_file is None else (1.0, 1.0, 1.0))
        rotation = quaternion_to_matrix(quaternion_xyzw)
        uid = pb.createMultiBody(
            mass,
            col,
            vis,
            basePosition=(np.asarray(position) + rotation @ com).tolist(),
            baseOrientation=list(quaternion_xyzw),
            baseInertialFramePosition=com.tolist(),
            physicsClientId=cid,
        )
        pb.changeDynamics(
            uid,
            -1,
            lateralFriction=cfg.lateral_friction,
            rollingFriction=cfg.rolling_friction,
            spinningFriction=cfg.spinning_friction,
            restitution=cfg.restitution,
            physicsClientId=cid,
        )
        if texture_file is not None:
            texture = pb.loadTexture(texture_file, physicsClientId=cid)
            pb.changeVisualShape(uid, -1, textureUniqueId=texture, physicsClientId=cid)
        radius = float(np.linalg.norm(geometry.vertices - com, axis=1).max())
        return Body(uid=uid, radius=radius, com=com)

    def _collision_shape(self, hulls: list[tuple]) -> int:
        """One convex hull, or a compound of hulls read from an OBJ with one group per piece
        (PyBullet takes no vertex arrays for compounds)."""
        cid = self.client
        if len(hulls) == 1:
            return pb.createCollisionShape(pb.GEOM_MESH, vertices=hulls[0][0].tolist(), physicsClientId=cid)
        lines, offset = [], 1
        for index, (vertices, faces, _, _) in enumerate(hulls):
            lines.append(f"o piece_{index}")
            lines.extend(f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices)
            lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces)
            offset += len(vertices)
        with tempfile.NamedTemporaryFile("w", suffix=".obj", prefix="clutter-shape-collision-") as handle:
            handle.write("\n".join(lines) + "\n")
            handle.flush()
            return pb.createCollisionShape(pb.GEOM_MESH, fileName=handle.name, physicsClientId=cid)

    def remove(self, body: Body) -> None:
        pb.removeBody(body.uid, physicsClientId=self.client)

    def pose(self, body: Body) -> np.ndarray:
        """T_world_obj (4, 4) of the instance's canonical frame."""
        position, quaternion = pb.getBasePositionAndOrientation(body.uid, physicsClientId=self.client)
        rotation = quaternion_to_matrix(np.asarray(quaternion))
        return make_transform(rotation, np.asarray(position) - rotation @ body.com)

    def pile_top(self, bodies: list[Body]) -> float:
        """Highest point of any body (0 when there are none)."""
        tops = [pb.getAABB(b.uid, physicsClientId=self.client)[1][2] for b in bodies]
        return max(tops, default=0.0)

    def step(self, steps: int) -> None:
        for _ in range(steps):
            pb.stepSimulation(physicsClientId=self.client)

    def inside(self, body: Body) -> bool:
        """Whether the body's canonical origin is over the workspace and not below the table."""
        centre = self.pose(body)[:3, 3]
        half = np.asarray(self.workspace.size) / 2
        return bool(np.all(np.abs(centre[:2]) <= half) and centre[2] >= -0.02)

    def at_rest(self, bodies: list[Body]) -> bool:
        """No point of any body inside the workspace moves faster than ``rest_speed``.
        Bodies that left the workspace are ignored: they are removed, not waited for."""
        for body in bodies:
            if not self.inside(body):
                continue
            linear, angular = pb.getBaseVelocity(body.uid, physicsClientId=self.client)
            if np.linalg.norm(linear) + np.linalg.norm(angular) * body.radius > self.physics.rest_speed:
                return False
        return True

    def settle(self, bodies: list[Body]) -> tuple[int, bool]:
        """Step until every body is at rest or the step cap is reached: (steps, at_rest)."""
        cfg = self.physics
        steps = 0
        while steps < cfg.max_settle_steps:
            self.step(cfg.rest_check_every)
            steps += cfg.rest_check_every
            if self.at_rest(bodies):
                return steps, True
        return steps, False


def create_visual_shape(client: int, geometry: InstanceGeometry, colour: tuple[float, float, float]) -> int:
    """A PyBullet visual shape of the instance's mesh, smooth-shaded, in its canonical frame."""
    arrays = geometry.bullet_arrays
    return pb.createVisualShape(pb.GEOM_MESH, rgbaColor=[*colour, 1.0], physicsClientId=client, **arrays)
