"""Reading a scene: our layout, or any BOP split with world-to-camera poses.

A plain BOP multi-view split (several images of one static scene, each with
``cam_R_w2c`` / ``cam_t_w2c`` in ``scene_camera.json``) reads as one multi-view scene;
``scene_objects.json`` and ``gt_shapes.npz`` are then absent and their fields are None.
Images load lazily, so opening a scene is cheap; every missing or corrupt file raises
ClutterShapeError naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from clutter_shape.dataset import layout
from clutter_shape.dataset.files import load_image, load_json, load_npz
from clutter_shape.dataset.records import InstanceGT
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.camera import Camera
from clutter_shape.objects.categories import category_id

_RGB_EXTENSIONS = ("png", "jpg", "jpeg", "tif")


@dataclass(frozen=True, eq=False)
class ViewData:
    """One view of a scene; images are read on first access."""

    scene_dir: Path
    view_id: int
    camera: Camera
    depth_scale: float
    gt_obj_ids: list[int] = field(default_factory=list)
    """obj_id of each scene_gt entry of this view, empty without scene_gt.json."""
    gt_instances: list[int] = field(default_factory=list)
    """Scene-wide instance index of each scene_gt entry. In our layout it is the entry's
    position (every view lists every instance in one order); for plain BOP scenes the
    entries are matched across views by obj_id and world position."""
    rgb_file: Path | None = None
    depth_file: Path | None = None
    """The images' paths where they do not follow the BOP layout (capture folders)."""

    @cached_property
    def rgb(self) -> np.ndarray:
        """(h, w, 3) uint8."""
        if self.rgb_file is not None:
            path = self.rgb_file
        else:
            for ext in _RGB_EXTENSIONS:
                path = layout.rgb_path(self.scene_dir, self.view_id, ext)
                if path.is_file():
                    break
            else:
                raise ClutterShapeError(f"missing file: {layout.rgb_path(self.scene_dir, self.view_id)}")
        image = load_image(path)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        image = image[..., :3]
        self._check_shape(image.shape[:2], path)
        return image

    @cached_property
    def depth(self) -> np.ndarray:
        """(h, w) float64 metres, 0 = no measurement."""
        path = self.depth_file or layout.depth_path(self.scene_dir, self.view_id)
        raw = load_image(path)
        if raw.ndim != 2:
            raise ClutterShapeError(f"depth image {path} must have one channel, has shape {raw.shape}")
        self._check_shape(raw.shape, path)
        if not np.any(raw):
            raise ClutterShapeError(f"empty depth image {path}: no pixel has a measurement")
        return raw.astype(np.float64) * self.depth_scale / 1000.0

    def mask_visib(self, gt_index: int) -> np.ndarray:
        """(h, w) bool visible mask of scene_gt entry ``gt_index``."""
        path = layout.mask_visib_path(self.scene_dir, self.view_id, gt_index)
        mask = load_image(path)
        if mask.ndim == 3:
            mask = mask[..., 0]
        self._check_shape(mask.shape, path)
        return mask > 127

    @property
    def has_masks(self) -> bool:
        return bool(self.gt_instances) and (self.scene_dir / layout.MASK_VISIB_DIR).is_dir()

    @cached_property
    def labels(self) -> np.ndarray:
        """(h, w) int32 scene-wide instance index of each pixel from the visible masks;
        -1 for none, everywhere when the scene has no masks."""
        labels = np.full((self.camera.height, self.camera.width), -1, dtype=np.int32)
        if self.has_masks:
            for index, instance in enumerate(self.gt_instances):
                labels[self.mask_visib(index)] = instance
        return labels

    def _check_shape(self, shape: tuple[int, ...], path: Path) -> None:
        if tuple(shape) != (self.camera.height, self.camera.width):
            raise ClutterShapeError(
                f"{path} is {shape[1]}x{shape[0]}, "
                + (
                    f"the view's depth image is {self.camera.width}x{self.camera.height} (colour and depth must be "
                    "registered to one size)"
                    if self.depth_file is not None
                    else f"scene_camera.json says {self.camera.width}x{self.camera.height}"
                )
            )


@dataclass(frozen=True, eq=False)
class SceneData:
    path: Path
    views: list[ViewData]
    objects: list[InstanceGT] | None
    """None for a plain BOP split without scene_objects.json."""
    seed: int | None = None
    workspace: tuple[float, float, float, float] | None = None
    """(xmin, xmax, ymin, ymax) world box (m) the fused cloud is cropped to, for captures
    (spec section 1b); None: the simulator's workspace (``FusionConfig``)."""

    @property
    def name(self) -> str:
        return self.path.name

    @cached_property
    def gt_shapes(self) -> dict[int, np.ndarray]:
        """inst_id -> (P, 3) float32 canonical-frame points of the complete shape."""
        data = load_npz(self.path / layout.GT_SHAPES)
        shapes = {}
        for obj in self.objects or []:
            key = layout.gt_shape_key(obj.inst_id)
            if key not in data:
                raise ClutterShapeError(f"{self.path / layout.GT_SHAPES} has no {key}")
            shapes[obj.inst_id] = data[key].astype(np.float32)
        return shapes


def _matrix(entry: dict, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    if key not in entry:
        raise ClutterShapeError(f"{where}: no {key!r}")
    try:
        return np.asarray(entry[key], dtype=np.float64).reshape(shape)
    except (TypeError, ValueError):
        raise ClutterShapeError(f"{where}: {key!r} must hold {int(np.prod(shape))} numbers") from None


def _camera_from_bop(entry: dict, where: str, fallback_size: tuple[int, int] | None) -> tuple[Camera, float]:
    if not isinstance(entry, dict):
        raise ClutterShapeError(f"{where}: must be a mapping")
    if "cam_R_w2c" not in entry or "cam_t_w2c" not in entry:
        raise ClutterShapeError(f"{where}: no cam_R_w2c / cam_t_w2c (a multi-view scene needs camera poses)")
    K = _matrix(entry, "cam_K", (3, 3), where)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ClutterShapeError(f"{where}: cam_K needs positive focal lengths")
    rotation = _matrix(entry, "cam_R_w2c", (3, 3), where)
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-5):
        raise ClutterShapeError(f"{where}: cam_R_w2c is not a rotation")
    translation = _matrix(entry, "cam_t_w2c", (3,), where) / 1000.0
    try:
        if "width" in entry and "height" in entry:
            width, height = int(entry["width"]), int(entry["height"])
        elif fallback_size is not None:
            width, height = fallback_size
        else:
            raise ClutterShapeError(f"{where}: no width / height")
        depth_scale = float(entry.get("depth_scale", 1.0))
    except (TypeError, ValueError):
        raise ClutterShapeError(f"{where}: width, height and depth_scale must be numbers") from None
    if width < 1 or height < 1 or not depth_scale > 0:
        raise ClutterShapeError(f"{where}: width, height and depth_scale must be positive")
    return Camera(K, rotation, translation, width, height), depth_scale


def _gt_entries(entries: object, camera: Camera, where: str) -> list[tuple[int, np.ndarray]]:
    """(obj_id, world position in metres) of each scene_gt entry of one view."""
    if not isinstance(entries, list):
        raise ClutterShapeError(f"{where}: must be a list of objects")
    out = []
    for index, entry in enumerate(entries):
        if not isinstance(entry, dict) or "obj_id" not in entry:
            raise ClutterShapeError(f"{where}[{index}]: needs obj_id, cam_R_m2c and cam_t_m2c")
        try:
            obj_id = int(entry["obj_id"])
        except (TypeError, ValueError):
            raise ClutterShapeError(f"{where}[{index}]: obj_id must be an integer") from None
        t_m2c = _matrix(entry, "cam_t_m2c", (3,), f"{where}[{index}]") / 1000.0
        out.append((obj_id, camera.R_w2c.T @ (t_m2c - camera.t_w2c)))
    return out


def match_instances(views: list[list[tuple[int, np.ndarray]]], tolerance: float = 0.01) -> list[list[int]]:
    """Scene-wide instance indices for the scene_gt entries of several views.

    Entries of different views are one instance when they share obj_id and their world
    positions lie within ``tolerance`` metres (the nearest such instance wins); within one
    view every entry is its own instance. Indices follow the order of first appearance.
    """
    instances: list[tuple[int, np.ndarray]] = []
    result = []
    for entries in views:
        taken: set[int] = set()
        indices = []
        for obj_id, position in entries:
            candidates = [
                (float(np.linalg.norm(other - position)), i)
                for i, (other_id, other) in enumerate(instances)
                if i not in taken and other_id == obj_id
            ]
            distance, match = min(candidates, default=(np.inf, -1))
            if distance > tolerance:
                match = len(instances)
                instances.append((obj_id, position))
            taken.add(match)
            indices.append(match)
        result.append(indices)
    return result


def _image_size(scene: Path, view_id: int) -> tuple[int, int] | None:
    path = layout.depth_path(scene, view_id)
    if not path.is_file():
        return None
    image = load_image(path)
    return image.shape[1], image.shape[0]


def is_scene(path: Path) -> bool:
    """Whether ``path`` is one scene (ours, plain BOP or a capture folder), not a split of them."""
    return (path / layout.SCENE_CAMERA).is_file() or (path / layout.CAPTURE).is_file()


def load_scene(path: str | Path) -> SceneData:
    """Open a scene folder (ours, plain BOP, or a capture folder: spec section 1b)."""
    path = Path(path)
    if not path.is_dir():
        raise ClutterShapeError(f"scene folder not found: {path}")
    if (path / layout.CAPTURE).is_file():
        from clutter_shape.dataset.capture import load_capture

        return load_capture(path)
    cameras = load_json(path / layout.SCENE_CAMERA)
    if not isinstance(cameras, dict) or not cameras:
        raise ClutterShapeError(f"{path / layout.SCENE_CAMERA}: lists no views")
    gt = load_json(path / layout.SCENE_GT) if (path / layout.SCENE_GT).is_file() else {}
    if not isinstance(gt, dict):
        raise ClutterShapeError(f"{path / layout.SCENE_GT}: must be a mapping of view ids")
    bad = [k for k in cameras if not str(k).isdigit()]
    if bad:
        raise ClutterShapeError(f"{path / layout.SCENE_CAMERA}: view id {bad[0]!r} is not an integer")
    keys = sorted(cameras, key=int)
    if gt and set(gt) != set(keys):
        raise ClutterShapeError(
            f"{path / layout.SCENE_GT} lists views {sorted(gt, key=int)}, {path / layout.SCENE_CAMERA} views {keys}: "
            "a scene's files must describe the same views"
        )
    parsed = []
    for key in keys:
        where = f"{path / layout.SCENE_CAMERA} view {key}"
        camera, depth_scale = _camera_from_bop(cameras[key], where, _image_size(path, int(key)))
        entries = _gt_entries(gt.get(key, []), camera, f"{path / layout.SCENE_GT} view {key}")
        parsed.append((int(key), camera, depth_scale, entries))
    instances = match_instances([entries for *_, entries in parsed])
    views = [
        ViewData(path, view_id, camera, depth_scale, [obj_id for obj_id, _ in entries], indices)
        for (view_id, camera, depth_scale, entries), indices in zip(parsed, instances, strict=True)
    ]
    objects, seed = None, None
    objects_path = path / layout.SCENE_OBJECTS
    if objects_path.is_file():
        data = load_json(objects_path)
        try:
            objects = [InstanceGT.from_json(o) for o in data["instances"]]  # type: ignore[index]
            seed = data.get("seed")  # type: ignore[union-attr]
        except (KeyError, TypeError, ValueError) as exc:
            raise ClutterShapeError(f"{objects_path}: malformed instance entry ({exc})") from None
        for obj in objects:
            try:
                category_id(obj.category)  # unknown categories fail here, with the known list
            except ClutterShapeError as exc:
                raise ClutterShapeError(f"{objects_path}: instance {obj.inst_id}: {exc}") from None
    return SceneData(path=path, views=views, objects=objects, seed=seed)


def scene_dirs(split: str | Path) -> list[Path]:
    """The complete scene folders of a split, in order (temporary folders skipped). A scene
    folder that lost its scene_camera.json (it has rgb/ or depth/) is not taken for a split
    of scenes named rgb and depth: it is refused, naming the missing file."""
    split = Path(split)
    if not split.is_dir():
        raise ClutterShapeError(f"split folder not found: {split}")
    if (split / layout.RGB_DIR).is_dir() or (split / layout.DEPTH_DIR).is_dir():
        raise ClutterShapeError(f"missing file: {split / layout.SCENE_CAMERA} (a scene folder needs its cameras)")
    return sorted(p for p in split.iterdir() if p.is_dir() and not p.name.startswith(layout.TMP_PREFIX))


def _split_scenes(dataset: Path, split: str, limit: int) -> list[Path]:
    """The first ``limit`` scenes of ``dataset/split``; a missing split is a one-line error."""
    if not (dataset / split).is_dir():
        raise ClutterShapeError(
            f"{dataset / split} not found: simulate it first (clutter-shape simulate {dataset} --split {split} ...)"
        )
    return scene_dirs(dataset / split)[:limit]


def train_val_scenes(dataset: Path, max_train: int, max_val: int) -> tuple[list[Path], list[Path]]:
    """The first scenes of ``dataset/train`` and ``dataset/val``, as training uses them."""
    train_dirs, val_dirs = _split_scenes(dataset, "train", max_train), _split_scenes(dataset, "val", max_val)
    if not train_dirs or not val_dirs:
        raise ClutterShapeError(f"{dataset}: the train and val splits need at least one scene each")
    return train_dirs, val_dirs


def some_scenes(dataset: Path, split: str, limit: int) -> list[Path]:
    """The first ``limit`` scenes of ``dataset/split``, at least one (a dataset that only
    validates, or only adds training scenes, needs no other split)."""
    dirs = _split_scenes(dataset, split, limit)
    if not dirs:
        raise ClutterShapeError(f"{dataset / split}: no scenes")
    return dirs


def val_scenes(dataset: Path, max_val: int) -> list[Path]:
    """The first scenes of ``dataset/val`` (a dataset that only validates needs no train split)."""
    return some_scenes(dataset, "val", max_val)
