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


def assert_same_json(actual: object, expected: object, where: str = "", tolerance: float = 1e-9) -> None:
    """Equal structure, keys, strings and integers; floats equal to ``tolerance`` (absolute
    and relative).

    Poses pass through small matrix products, and NumPy hands those to OpenBLAS, whose
    kernels differ by CPU (AVX2 against AVX-512): the last bits of a pose differ between
    machines while every pixel agrees, so a JSON file's text cannot be a machine-free digest.
    """
    if isinstance(expected, float) or isinstance(actual, float):
        assert type(actual) is type(expected), f"{where}: {actual!r} != {expected!r}"
        assert abs(actual - expected) <= tolerance * max(1.0, abs(expected)), f"{where}: {actual!r} != {expected!r}"
    elif isinstance(expected, dict):
        assert isinstance(actual, dict) and sorted(actual) == sorted(expected), where
        for key, value in expected.items():
            assert_same_json(actual[key], value, f"{where}.{key}", tolerance)
    elif isinstance(expected, list):
        assert isinstance(actual, list) and len(actual) == len(expected), where
        for index, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_same_json(a, e, f"{where}[{index}]", tolerance)
    else:
        assert actual == expected and type(actual) is type(expected), f"{where}: {actual!r} != {expected!r}"
