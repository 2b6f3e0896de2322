"""Where derived files (convex decompositions, ...) are cached between runs."""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "CLUTTER_SHAPE_CACHE"


def cache_dir(kind: str) -> Path:
    """``$CLUTTER_SHAPE_CACHE/<kind>`` or ``~/.cache/clutter-shape/<kind>``, created on demand."""
    root = os.environ.get(CACHE_ENV)
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "clutter-shape"
    path = base / kind
    path.mkdir(parents=True, exist_ok=True)
    return path
