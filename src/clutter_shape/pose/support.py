"""The table the pile stands on: no hypothesis may put surface below it.

The world frame of every scene and capture has the table top at z = 0, z up (spec section 1).
The cameras never see an object's underside, so a partial cloud leaves open how far an object
reaches down: a tuna can seen from above fits a template twice its height as well as its own
(the missing half sunk into the table), and a banana rolled about its chord dips one end under
the table while the other floats. Free space (``pose.views``) forgives both, since surface
behind the measured table depth is hidden, not seen through. The table does not: surface
below z = 0 is impossible. It costs the search's hypotheses their squared depth under the
table (``below_table_cost``) and enters the final ICP as pairs of the sunken template samples
with the table plane (``table_pairs``), so that the fit lifts the object or shortens it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CM = 100.0


@dataclass(frozen=True)
class TableConfig:
    """How surface below the table top (world z = 0) is paid for."""

    margin: float = 0.003
    """Metres a surface sample may sink without cost: the depth noise at the table and the
    template's rounding of a flat base (the fused cloud drops table points below 3 mm)."""
    cap: float = 0.03
    """Metres at which one sample's cost in the search stops growing."""
    weight: float = 1.0
    """Weight of the search's cost (cm^2) against the fit's score (cm^2); 0 turns it off."""
    icp_weight: float = 1.0
    """Weight of each sunken template sample's pair with the table in the final ICP, against
    an observed point's 1; 0 leaves the table out of the fit."""

    def __post_init__(self) -> None:
        if not (self.margin >= 0 and self.cap > 0 and self.weight >= 0 and self.icp_weight >= 0):
            raise ValueError(f"table settings out of range: {self}")


def below_table_cost(surfaces: np.ndarray, config: TableConfig) -> np.ndarray:
    """(k,) mean squared depth (cm^2, each sample's capped) below the table of k hypotheses'
    surface samples (k, s, 3), world metres; samples within ``config.margin`` are free."""
    depth = np.clip(-np.asarray(surfaces, dtype=np.float64)[..., 2] - config.margin, 0.0, config.cap)
    return ((depth * CM) ** 2).mean(axis=-1)


def table_pairs(
    surface: np.ndarray, rotation: np.ndarray, translation: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Of C poses at once: which template samples ``surface`` (C, s, 3, canonical frame) each
    pose (``rotation`` (C, 3, 3), ``translation`` (C, 3)) puts more than ``margin`` below the
    table (a (C, s) mask), every sample's height above the table ((C, s), metres) and the
    (C, 3) plane normals in the canonical frame. A sunken sample's foot on the table plane is
    ``sample - height * normal``; as a point-to-plane pair of the ICP (foot, sample, normal),
    the residual is the sample's depth below the table, and the fit moves the table relative
    to the object as it moves the observed points."""
    normal = rotation[:, 2]  # R^T e_z: the world's up in the canonical frame
    height = np.einsum("csi,ci->cs", surface, normal) + translation[:, 2:3]
    return height < -margin, height, normal
