"""Whether a split is held out: what its ``dataset.json`` says about the instances and seed.

A figure is a held-out figure only if nothing the models learnt from is in its scenes
(docs/protocol.md). Two things in a dataset's own record say a split is not: it was
simulated with the training instances (``--instances train``: a validation split is, by
design), or with the seed of a training split of the same dataset (the same scenes again,
or the same stream of piles). ``evaluate`` refuses such a split unless asked to score it
anyway (``--allow-seen``), and then labels every table and the JSON with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clutter_shape.dataset import layout
from clutter_shape.dataset.files import load_json
from clutter_shape.errors import ClutterShapeError


@dataclass(frozen=True)
class Provenance:
    """What a split's dataset says of it; ``reason`` is None for a held-out split."""

    split: str
    reason: str | None

    @property
    def held_out(self) -> bool:
        return self.reason is None


def require_frames_v2(split_dir: Path) -> None:
    """Refuse, in one line, a split whose dataset was written with frames version 1: its
    poses are in frames no geometry fixes, so pose errors against them mean nothing. A
    split without a ``dataset.json`` passes (a plain BOP folder has no such record)."""
    path = Path(split_dir).parent / layout.DATASET_JSON
    if not path.is_file():
        return
    manifest = load_json(path)
    if isinstance(manifest, dict) and manifest.get("format") == layout.FORMAT_V1:
        raise ClutterShapeError(
            f"{path}: a {layout.FORMAT_V1} dataset (canonical frames version 1) has no pose metrics; "
            f"simulate it again (clutter-shape simulate writes {layout.FORMAT})"
        )


def is_training_split(name: str) -> bool:
    """Splits the training commands read: ``train`` and names that start with it."""
    return name.startswith("train")


def split_provenance(split_dir: Path) -> Provenance:
    """The provenance of ``split_dir`` (DATASET/SPLIT) from DATASET/dataset.json. A split
    without a record (a folder of scenes made some other way) cannot be shown to be seen,
    and passes as held out."""
    split_dir = Path(split_dir)
    path = split_dir.parent / layout.DATASET_JSON
    if not path.is_file():
        return Provenance(split_dir.name, None)
    manifest = load_json(path)
    splits = manifest.get("splits") if isinstance(manifest, dict) else None
    if not isinstance(splits, dict):
        raise ClutterShapeError(f"{path}: 'splits' must be an object of split settings")
    own = splits.get(split_dir.name)
    if not isinstance(own, dict):
        return Provenance(split_dir.name, None)
    if is_training_split(split_dir.name):
        return Provenance(split_dir.name, f"{split_dir} is a training split ({path})")
    if own.get("instances") == "train":
        return Provenance(split_dir.name, f"{split_dir} was simulated with the training instances ({path})")
    for name, settings in splits.items():
        if is_training_split(name) and isinstance(settings, dict) and settings.get("seed") == own.get("seed"):
            return Provenance(
                split_dir.name, f"{split_dir} has the seed {own.get('seed')} of the training split {name!r} ({path})"
            )
    return Provenance(split_dir.name, None)
