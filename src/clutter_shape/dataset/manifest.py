"""``dataset.json``: what a dataset holds and the settings that made each split."""

from __future__ import annotations

import json
from pathlib import Path

from clutter_shape.dataset import layout
from clutter_shape.dataset.files import load_json, save_json_atomic
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES


def new_manifest(rig: dict, library: dict, simulation: dict) -> dict:
    return {
        "format": layout.FORMAT,
        "categories": list(CATEGORY_NAMES),
        "rig": rig,
        "library": library,
        "simulation": simulation,
        "splits": {},
    }


def register_split(root: Path, manifest: dict, split: str, settings: dict) -> dict:
    """Merge ``manifest`` and the split's ``settings`` into ``root/dataset.json``.

    A dataset holds one rig, one library and one simulation configuration; a split keeps
    the settings it was first generated with, except that it may grow (more scenes).
    Conflicts raise ClutterShapeError instead of mixing incompatible scenes.
    """
    path = root / layout.DATASET_JSON
    manifest = json.loads(json.dumps(manifest))  # compare as stored: tuples become lists
    if path.exists():
        existing = load_json(path)
        if not isinstance(existing, dict) or existing.get("format") != layout.FORMAT:
            found = existing.get("format") if isinstance(existing, dict) else None
            raise ClutterShapeError(
                f"{path} is a {found} dataset, not {layout.FORMAT}: simulate into a new output folder"
                if found == layout.FORMAT_V1
                else f"{path} is not a {layout.FORMAT} dataset"
            )
        if isinstance(existing.get("simulation"), dict):
            # Datasets written before the sensor model had exact depth: say so, and compare.
            existing["simulation"].setdefault("sensor", {"kind": "ideal"})
        for key in ("categories", "rig", "library", "simulation"):
            if existing.get(key) != manifest[key]:
                hint = " (--library and --sensor choose them: a dataset made before both existed is ycb and ideal)"
                raise ClutterShapeError(
                    f"{root} was made with a different {key}; write to a new output folder"
                    + (hint if key in ("library", "simulation") else "")
                )
        manifest = existing
    previous = manifest["splits"].get(split)
    if previous is not None:
        fixed = {k: v for k, v in settings.items() if k != "scenes"}
        if {k: previous.get(k) for k in fixed} != fixed:
            changed = ", ".join(k for k in fixed if previous.get(k) != fixed[k])
            raise ClutterShapeError(
                f"split {split!r} in {root} was generated with other settings ({changed}); "
                "use a new split name or output folder"
            )
        settings = {**settings, "scenes": max(settings["scenes"], previous.get("scenes", 0))}
    manifest = {**manifest, "splits": {**manifest["splits"], split: settings}}
    save_json_atomic(path, manifest)
    return manifest
