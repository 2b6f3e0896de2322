"""Content digests of a scene folder: one SHA-256 per file, of what the file holds.

PNGs are hashed as decoded arrays and ``.npz`` files per array, so a digest compares the
pixels, depths and points a scene carries, not the compressor's bytes (a new zlib may
pack the same image differently). JSON files are hashed as their text.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from PIL import Image


def _array_digest(array: np.ndarray) -> str:
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def scene_digest(scene_dir: Path) -> dict[str, str]:
    """``relative path -> sha256`` for every file of ``scene_dir`` (npz: one entry per key)."""
    out: dict[str, str] = {}
    for path in sorted(p for p in scene_dir.rglob("*") if p.is_file()):
        name = path.relative_to(scene_dir).as_posix()
        if path.suffix == ".png":
            with Image.open(path) as image:
                out[name] = _array_digest(np.asarray(image))
        elif path.suffix == ".npz":
            with np.load(path) as data:
                for key in sorted(data.files):
                    out[f"{name}:{key}"] = _array_digest(data[key])
        else:
            out[name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out
