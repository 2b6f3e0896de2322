"""Simulating one clutter scene: drop the pile, let it settle, render the rig."""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from clutter_shape.bullet import pybullet as pb
from clutter_shape.dataset.cloud import backproject_view
from clutter_shape.dataset.records import InstanceGT, SceneRecord, ViewRecord
from clutter_shape.geometry.camera import Camera
from clutter_shape.geometry.pointcloud import FusionConfig, fuse_views
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.objects.handles import handle_mask, handle_visible
from clutter_shape.objects.instance import InstanceGeometry, instance_geometry
from clutter_shape.objects.library import InstanceSet, ObjectLibrary
from clutter_shape.sim.config import SimulationConfig
from clutter_shape.sim.physics import Body, World, create_visual_shape
from clutter_shape.sim.render import Light, Silhouette, gt_info_entry, projected_box, render
from clutter_shape.sim.rig import build_cameras
from clutter_shape.sim.sampling import InstanceSpec, random_light, random_quaternion, sample_instances
from clutter_shape.sim.sensor import apply_sensor


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` of a run with ``seed``: independent of worker order."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


HANDLE_SAMPLES = 8192
"""True surface points a mug's handle is found among (uniform over the area)."""

SENSOR_STREAM = 0x5E4
"""Key of the sensor model's random stream: drawn apart from the scene's own generator,
so that adding sensor noise changes no object, pose or light of a scene."""


class Simulator:
    """Makes scenes from one library and configuration.

    Besides the five views, each instance is rendered alone for its unoccluded silhouette
    (BOP's ``px_count_all``), cropped to the instance's projected box so that it costs a
    few milliseconds rather than a full frame.
    """

    def __init__(self, library: ObjectLibrary, instances: InstanceSet, config: SimulationConfig | None = None):
        self.config = config or SimulationConfig()
        self.library = library
        self.pool = library.instance_pool(instances)
        self.cameras: list[Camera] = build_cameras(self.config.rig)
        self.world = World(self.config.physics, self.config.workspace)
        self.mask_client = pb.connect(pb.DIRECT)
        self._tmp: tempfile.TemporaryDirectory | None = None  # made for the first texture
        self._texture_files: dict[int, str] = {}

    def close(self) -> None:
        self.world.close()
        if self.mask_client >= 0:
            pb.disconnect(physicsClientId=self.mask_client)
            self.mask_client = -1
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _texture_file(self, spec: InstanceSpec, geometry: InstanceGeometry) -> str | None:
        if geometry.texture is None:
            return None
        path = self._texture_files.get(spec.model.obj_id)
        if path is None:
            if self._tmp is None:
                self._tmp = tempfile.TemporaryDirectory(prefix="clutter-shape-textures-")
            path = str(Path(self._tmp.name) / f"texture_{spec.model.obj_id}.png")
            geometry.texture.save(path)
            self._texture_files[spec.model.obj_id] = path
        return path

    def simulate(self, num_objects: int, seed: int) -> SceneRecord:
        """One scene of ``num_objects`` drops, fully determined by ``seed``."""
        cfg = self.config
        rng = np.random.default_rng(seed)
        specs = sample_instances(rng, self.library, self.pool, num_objects, cfg.deformation, cfg.colour_range)
        light = random_light(rng)
        geometries = [instance_geometry(self.library, s.model, s.deformation) for s in specs]
        sample_seeds = rng.integers(0, 2**31 - 1, size=len(specs))

        world = self.world
        world.reset()
        world.add_walls()
        bodies: list[Body] = []
        half = np.asarray(cfg.workspace.size) / 2 - cfg.workspace.spawn_margin
        for spec, geometry in zip(specs, geometries, strict=True):
            radius = float(np.linalg.norm(geometry.vertices, axis=1).max())
            position = np.array(
                [*rng.uniform(-half, half), world.pile_top(bodies) + cfg.physics.drop_clearance + radius]
            )
            body = world.add_object(
                geometry, position, random_quaternion(rng), spec.colour, self._texture_file(spec, geometry)
            )
            bodies.append(body)
            world.step(cfg.physics.drop_interval_steps)
        steps_walls, rest_walls = world.settle(bodies)
        world.remove_walls()
        steps_free, rest_free = world.settle(bodies)

        kept, removed = [], []
        for i, body in enumerate(bodies):
            if world.inside(body):
                kept.append(i)
                continue
            centre = world.pose(body)[:3, 3]
            world.remove(body)
            removed.append(
                {
                    "obj_id": specs[i].model.obj_id,
                    "category": specs[i].model.category,
                    "source_model": specs[i].model.name,
                    "position": [float(c) for c in centre],
                    "reason": "left the workspace",
                }
            )

        poses = {i: world.pose(bodies[i]) for i in kept}
        instances = [
            InstanceGT(
                inst_id=inst_id,
                obj_id=specs[i].model.obj_id,
                category=specs[i].model.category,
                source_model=specs[i].model.name,
                T_world_obj=poses[i],
                extent=geometries[i].extent,
                deformation=specs[i].deformation,
                colour=specs[i].colour,
                held_out_deformation=specs[i].held_out,
            )
            for inst_id, i in enumerate(kept)
        ]
        gt_points = [geometries[i].sample_surface(cfg.gt_shape_points, int(sample_seeds[i])) for i in kept]
        sensor_rng = np.random.default_rng([seed, SENSOR_STREAM])
        views = self._render_views(
            light, [bodies[i] for i in kept], [geometries[i] for i in kept], instances, sensor_rng
        )
        instances = self._with_handle_visibility(instances, [geometries[i] for i in kept], views)
        settle = {
            "steps_with_walls": steps_walls,
            "steps_without_walls": steps_free,
            "at_rest": bool(rest_walls and rest_free),
        }
        return SceneRecord(
            seed=seed, instances=instances, gt_points=gt_points, views=views, removed=removed, settle=settle
        )

    def _with_handle_visibility(
        self, instances: list[InstanceGT], geometries: list[InstanceGeometry], views: list[ViewRecord]
    ) -> list[InstanceGT]:
        """Each mug with ``handle_visible`` (spec section 1): whether the fused observed cloud,
        as every reader fuses it, has points on the handle's true surface."""
        mugs = [k for k, inst in enumerate(instances) if inst.category == "mug"]
        if not mugs:
            return instances
        parts = (backproject_view(view, with_labels=False) for view in views)  # type: ignore[arg-type]
        cloud, _ = fuse_views(parts, FusionConfig(workspace_size=self.config.workspace.size))
        out = list(instances)
        for k in mugs:
            surface = geometries[k].sample_surface(HANDLE_SAMPLES, seed=k)
            handle = transform_points(instances[k].T_world_obj, surface[handle_mask(surface)])
            out[k] = replace(instances[k], handle_visible=handle_visible(handle, cloud.points))
        return out

    def _render_views(
        self,
        light: Light,
        bodies: list[Body],
        geometries: list[InstanceGeometry],
        instances: list[InstanceGT],
        sensor_rng: np.random.Generator,
    ) -> list[ViewRecord]:
        """Render every view, then pass it through the sensor model: masks come from the
        exact render, colour and depth from the sensor (BOP's px_count_valid counts the
        pixels where the sensor measured depth)."""
        rig, sensor = self.config.rig, self.config.sensor
        images = [render(self.world.client, camera, rig.near, rig.far, light) for camera in self.cameras]
        silhouettes = self._silhouettes(geometries, instances)
        views = []
        for k, (camera, image) in enumerate(zip(self.cameras, images, strict=True)):
            masks = [image.body == body.uid for body in bodies]
            rgb, depth = apply_sensor(image.rgb, image.depth, image.body, camera, sensor, sensor_rng)
            gt_info = [gt_info_entry(silhouettes[i][k], mask, depth > 0) for i, mask in enumerate(masks)]
            views.append(ViewRecord(camera=camera, rgb=rgb, depth=depth, masks_visib=masks, gt_info=gt_info))
        return views

    def _silhouettes(self, geometries: list[InstanceGeometry], instances: list[InstanceGT]) -> list[list[Silhouette]]:
        """Per instance, per view: the instance seen alone, on BOP's enlarged canvas.

        A second, visual-only client holds one instance at a time: TinyRenderer pays for
        every body in its client, even far out of view, so this keeps the crops cheap.
        """
        rig, cid = self.config.rig, self.mask_client
        pb.resetSimulation(physicsClientId=cid)
        result = []
        for geometry, instance in zip(geometries, instances, strict=True):
            pose = instance.T_world_obj
            uid = pb.createMultiBody(
                0,
                -1,
                create_visual_shape(cid, geometry, (1.0, 1.0, 1.0)),
                basePosition=pose[:3, 3].tolist(),
                baseOrientation=Rotation.from_matrix(pose[:3, :3]).as_quat().tolist(),
                physicsClientId=cid,
            )
            world_vertices = transform_points(pose, geometry.vertices)
            per_view = []
            for camera in self.cameras:
                box = projected_box(camera, world_vertices, rig.near)
                if box is None:
                    per_view.append(Silhouette(0, 0, np.zeros((0, 0), dtype=bool)))
                    continue
                u0, v0, u1, v1 = box
                crop = render(cid, camera, rig.near, rig.far, Light(), crop=(u0, v0, u1 - u0, v1 - v0))
                per_view.append(Silhouette(u0, v0, crop.body == uid))
            pb.removeBody(uid, physicsClientId=cid)
            result.append(per_view)
        return result
