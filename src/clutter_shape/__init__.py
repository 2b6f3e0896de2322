"""clutter-shape: category-level shape estimation for densely cluttered objects.

The stages live in one package each: ``objects`` (the object library), ``sim`` (PyBullet
clutter scenes and the camera rig), ``dataset`` (the BOP-compatible files on disk and
capture folders), ``geometry`` (cameras, fused point clouds, projection, box IoU),
``segmentation``, ``pose``, ``shape``, ``evaluation``, ``report`` and ``cli``;
``pipeline.Pipeline`` runs them end to end (``from clutter_shape import Pipeline``).
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    """``from clutter_shape import Pipeline, PipelineConfig`` without importing torch and the
    models' code for every other use of the package (the CLI's --help, the readers)."""
    if name in ("Pipeline", "PipelineConfig", "Prediction"):
        from clutter_shape import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'clutter_shape' has no attribute {name!r}")
