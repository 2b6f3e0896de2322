"""The PyBullet module, imported without its "pybullet build time" banner on stderr."""

from clutter_shape.native_output import silence_native_output

with silence_native_output():
    import pybullet

__all__ = ["pybullet"]
