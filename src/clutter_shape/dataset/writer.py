"""Writing a simulated scene as a BOP-compatible scene folder (spec section 1).

BOP files carry millimetres (``cam_t_w2c``, ``cam_t_m2c``, depth * depth_scale); our own
files (``scene_objects.json``, ``gt_shapes.npz``) carry metres. The folder is built under a
temporary name and renamed into place last, so a scene folder is complete or absent.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from clutter_shape.dataset import layout
from clutter_shape.dataset.files import save_json, save_npz, save_png
from clutter_shape.dataset.records import SceneRecord

_UINT16_MAX = np.iinfo(np.uint16).max


def _floats(array: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(array, dtype=np.float64).reshape(-1)]


def encode_depth(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """(h, w) metres -> uint16 with depth_mm = value * depth_scale; 0 stays "no measurement"."""
    value = np.rint(np.asarray(depth_m, dtype=np.float64) * 1000.0 / depth_scale)
    if np.any(value > _UINT16_MAX):
        raise ValueError(f"depth beyond {_UINT16_MAX * depth_scale / 1000:.2f} m cannot be stored at this depth_scale")
    return value.astype(np.uint16)


def scene_camera_json(record: SceneRecord, depth_scale: float) -> dict:
    return {
        str(k): {
            "cam_K": _floats(v.camera.K),
            "cam_R_w2c": _floats(v.camera.R_w2c),
            "cam_t_w2c": _floats(v.camera.t_w2c * 1000.0),
            "depth_scale": depth_scale,
            "width": v.camera.width,
            "height": v.camera.height,
        }
        for k, v in enumerate(record.views)
    }


def scene_gt_json(record: SceneRecord) -> dict:
    out = {}
    for k, view in enumerate(record.views):
        entries = []
        for inst in record.instances:
            rotation = view.camera.R_w2c @ inst.T_world_obj[:3, :3]
            translation = view.camera.R_w2c @ inst.T_world_obj[:3, 3] + view.camera.t_w2c
            entries.append(
                {"obj_id": inst.obj_id, "cam_R_m2c": _floats(rotation), "cam_t_m2c": _floats(translation * 1000.0)}
            )
        out[str(k)] = entries
    return out


def scene_objects_json(record: SceneRecord) -> dict:
    return {
        "instances": [inst.to_json() for inst in record.instances],
        "removed": record.removed,
        "settle": record.settle,
        "seed": record.seed,
    }


def write_scene(split_dir: Path, index: int, record: SceneRecord, depth_scale: float) -> Path:
    """Write scene ``index`` of a split atomically; returns the final folder."""
    final = split_dir / layout.scene_name(index)
    tmp = layout.temp_scene_dir(split_dir, index)
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        for sub in (layout.RGB_DIR, layout.DEPTH_DIR, layout.MASK_VISIB_DIR):
            (tmp / sub).mkdir(parents=True)
        save_json(tmp / layout.SCENE_CAMERA, scene_camera_json(record, depth_scale))
        save_json(tmp / layout.SCENE_GT, scene_gt_json(record))
        save_json(tmp / layout.SCENE_GT_INFO, {str(k): v.gt_info for k, v in enumerate(record.views)})
        save_json(tmp / layout.SCENE_OBJECTS, scene_objects_json(record))
        save_npz(
            tmp / layout.GT_SHAPES,
            {
                layout.gt_shape_key(inst.inst_id): points
                for inst, points in zip(record.instances, record.gt_points, strict=True)
            },
        )
        for k, view in enumerate(record.views):
            save_png(layout.rgb_path(tmp, k), view.rgb)
            save_png(layout.depth_path(tmp, k), encode_depth(view.depth, depth_scale))
            for i, mask in enumerate(view.masks_visib):
                save_png(layout.mask_visib_path(tmp, k, i), mask.astype(np.uint8) * 255)
        try:
            tmp.rename(final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(tmp)  # another run completed this scene first: same seed, same files
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
