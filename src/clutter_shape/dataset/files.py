"""Reading and writing the file types of a dataset, with errors that name the file.

Writers are deterministic: the same data gives the same bytes (sorted JSON keys, zip
entries with a fixed timestamp), which the simulator's reproducibility relies on.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from clutter_shape.atomic_io import atomic_write
from clutter_shape.errors import ClutterShapeError

__all__ = [
    "atomic_write",
    "load_image",
    "load_json",
    "load_npz",
    "save_json",
    "save_json_atomic",
    "save_npz",
    "save_png",
]

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def load_json(path: Path) -> object:
    """Parse a JSON file; missing or corrupt files raise ClutterShapeError."""
    if not path.is_file():
        raise ClutterShapeError(f"missing file: {path}")
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ClutterShapeError(f"corrupt JSON in {path}: {exc}") from None


def dumps_json(data: object) -> str:
    return json.dumps(data, indent=1, sort_keys=True) + "\n"


def save_json(path: Path, data: object) -> None:
    path.write_text(dumps_json(data), encoding="utf-8")


def save_json_atomic(path: Path, data: object) -> None:
    """Write JSON so that ``path`` is never seen half-written."""
    with atomic_write(path) as handle:
        handle.write(dumps_json(data).encode("utf-8"))


def load_image(path: Path) -> np.ndarray:
    """An image file as a numpy array (uint8 or uint16), errors naming the file."""
    if not path.is_file():
        raise ClutterShapeError(f"missing file: {path}")
    try:
        with Image.open(path) as image:
            image.load()
            array = np.asarray(image)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ClutterShapeError(f"corrupt image {path}: {exc}") from None
    if image.mode == "I":  # 16-bit PNGs some writers store as 32-bit integers
        if array.size and (array.min() < 0 or array.max() > np.iinfo(np.uint16).max):
            raise ClutterShapeError(f"image {path} holds values outside 0..65535")
        array = array.astype(np.uint16)
    return array


def save_png(path: Path, array: np.ndarray) -> None:
    """Save (h, w, 3) uint8, (h, w) uint8 or (h, w) uint16 as PNG."""
    if array.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"cannot save {array.dtype} as PNG")
    Image.fromarray(array).save(path, format="PNG", compress_level=1)  # uint16 -> mode I;16


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like ``np.savez_compressed`` but byte-reproducible (fixed zip timestamps, sorted keys),
    and atomic: the archive is built in memory and renamed into place, so a failed write (a
    full disk) leaves the old file or none, never part of one or a temporary beside it."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key in sorted(arrays):
            array_bytes = io.BytesIO()
            np.lib.format.write_array(array_bytes, np.ascontiguousarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, array_bytes.getvalue())
    with atomic_write(path) as handle:
        handle.write(buffer.getvalue())


def load_npz(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ClutterShapeError(f"missing file: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, KeyError, NotImplementedError) as exc:
        raise ClutterShapeError(
            f"corrupt archive {path}: {str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__}"
        ) from None
