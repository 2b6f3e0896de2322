"""The procedural object library: a fixed, seeded set of generated instances per category.

Every category gets ``train`` instances drawn from the training parameter ranges and
``test`` (held-out) instances drawn from the wider or disjoint held-out ranges
(``objects/procedural/ranges.json``). The set is finite so that each instance is an
ordinary library model with a BOP ``obj_id``, listed by ``clutter-shape library`` and
recorded in ``dataset.json`` with the parameters that made it. Box-cage deformation is
applied on top at simulation time, as for the YCB meshes.

Meshes are generated on first use and cached on disk under a hash of the category,
parameters, seed and generator version, so worker processes and later runs load them.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from clutter_shape.atomic_io import atomic_write
from clutter_shape.cache import cache_dir
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.procedural import ProceduralMesh, generate, load_ranges, sample_parameters

PROCEDURAL_PREFIX = "procedural:"
GENERATOR_VERSION = "4"
"""Bump when a generator changes its output: cached meshes of other versions are not used."""


@dataclass(frozen=True)
class ProceduralLibraryConfig:
    """How many generated instances each category gets, and the seed that draws them."""

    train_per_category: int = 40
    """Training instances per category: with 5-15 objects a scene and 300 training scenes
    each is seen in about 20 scenes (with a fresh box-cage deformation each time)."""
    test_per_category: int = 10
    """Held-out instances per category, from the held-out parameter ranges."""
    seed: int = 0
    categories: tuple[str, ...] = CATEGORY_NAMES

    def to_json(self) -> dict:
        data = asdict(self)
        data["categories"] = list(self.categories)
        return data


@dataclass(frozen=True)
class ProceduralSpec:
    """What makes one procedural instance."""

    category: str
    params: dict[str, float]
    seed: int

    def key(self) -> str:
        """Content hash of the instance (with the generator version): its cache file name."""
        text = json.dumps(
            {"category": self.category, "params": self.params, "seed": self.seed, "version": GENERATOR_VERSION},
            sort_keys=True,
        )
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def to_json(self) -> dict:
        return {"params": {k: float(v) for k, v in self.params.items()}, "seed": self.seed}


def procedural_specs(config: ProceduralLibraryConfig) -> list[tuple[str, str, ProceduralSpec]]:
    """(name, split, spec) of every instance, in library order: per category, the training
    instances, then the held-out ones. Instance i of a category depends only on the seed,
    the category and i, so growing the counts keeps the earlier instances."""
    out = []
    for category in config.categories:
        index = CATEGORY_NAMES.index(category)
        for held_out, count, split in (
            (False, config.train_per_category, "train"),
            (True, config.test_per_category, "test"),
        ):
            for i in range(count):
                rng = np.random.default_rng([config.seed, index, int(held_out), i])
                params = sample_parameters(category, rng, held_out=held_out)
                seed = int(rng.integers(0, 2**31 - 1))
                name = f"procedural_{category}_{'heldout' if held_out else 'train'}_{i:03d}"
                out.append((name, split, ProceduralSpec(category, params, seed)))
    return out


def _save(path: Path, mesh: ProceduralMesh) -> None:
    png = io.BytesIO()
    mesh.texture.save(png, format="PNG")
    arrays = {
        "vertices": mesh.vertices,
        "faces": mesh.faces,
        "uv": mesh.uv,
        "texture_png": np.frombuffer(png.getvalue(), np.uint8),
    }
    for i, piece in enumerate(mesh.pieces or []):
        arrays[f"piece_{i:03d}"] = piece
    with atomic_write(path) as handle:
        np.savez(handle, **arrays)


def _load(path: Path) -> ProceduralMesh | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            pieces = [data[k] for k in sorted(k for k in data.files if k.startswith("piece_"))]
            texture = Image.open(io.BytesIO(data["texture_png"].tobytes())).convert("RGB")
            return ProceduralMesh(
                vertices=data["vertices"].astype(np.float64),
                faces=data["faces"].astype(np.int64),
                uv=data["uv"].astype(np.float64),
                texture=texture,
                pieces=pieces or None,
            )
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        return None  # a damaged cache entry is made again


def generated_mesh(spec: ProceduralSpec) -> ProceduralMesh:
    """The instance's mesh, from the disk cache or generated (and then cached)."""
    path = cache_dir("procedural") / f"{spec.key()}.npz"
    if path.is_file():
        cached = _load(path)
        if cached is not None:
            return cached
    mesh = generate(spec.category, spec.params, spec.seed)
    _save(path, mesh)
    return mesh


def ranges_json() -> dict:
    """The parameter-range table, as dataset.json records it."""
    return {category: ranges.to_json() for category, ranges in load_ranges().items()}
