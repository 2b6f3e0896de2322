"""clutter-shape: category-level shape estimation for densely cluttered objects.

The stages live in one package each: ``objects`` (the object library), ``sim``
(PyBullet clutter scenes and the camera rig), ``dataset`` (the BOP-compatible files
on disk), ``geometry`` (cameras, fused point clouds, projection) and ``cli``.
"""

__version__ = "0.1.0"
