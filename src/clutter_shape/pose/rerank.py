"""The search's best few hypotheses refined on every point, and ranked again.

The search (``pose.hypotheses``, ``pose.joint_fit``) scores each start on a few dozen sampled
points: enough to find the right basin for most instances, too few to see what tells the last
candidates apart. A mug's handle holds a few percent of its points, two or three of 64, and a
handle turned the wrong way costs the fit almost nothing. Here the ``candidates`` best
hypotheses of an instance that its group keeps apart by more than ``distinct`` degrees, and
the winner turned by the half turns (a mug's also about z, every 30 degrees), are each
refined by the final ICP on every observed point (``pose.icp``, with the table), and ranked
by what the refined pose explains: every observed point's squared distance to the placed
template (capped), plus the free space of every camera and the table (``pose.views``,
``pose.support``) as the search scores them, and the disagreement with the network's
coordinates at a weight of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clutter_shape.geometry.transforms import rotation_z
from clutter_shape.objects.symmetry import TURN_X, TURN_Y, TURN_Z

CM = 100.0

HALF_TURNS = np.stack([TURN_X, TURN_Y, TURN_Z])
"""Turns of the winner (in its own frame) that keep its outline and change what matters: a
bottle's cap for its base, a banana's bend, a box's faces."""
HANDLE_STEPS = 12
"""A mug's winner is also turned about its z every 30 degrees: the handle is a few percent of
the points, and the fit finds it only from within about 15 degrees."""


def turns_of(frame: str) -> np.ndarray:
    """(k, 3, 3) turns of a winner of canonical-frame rule ``frame`` that are ranked too: the
    half turns, and for a mug every ``HANDLE_STEPS``-th of a turn about z."""
    if frame != "mug":
        return HALF_TURNS
    about_z = np.stack([rotation_z(2 * np.pi * k / HANDLE_STEPS) for k in range(1, HANDLE_STEPS)])
    return np.concatenate([HALF_TURNS, about_z])


@dataclass(frozen=True)
class RerankConfig:
    """How many of the search's hypotheses are refined and ranked again."""

    candidates: int = 3
    """Hypotheses per instance refined on every point; 1 keeps the search's winner."""
    distinct: float = 10.0
    """Degrees (under the instance's group) by which a candidate must differ from every better
    one: closer ones end in the same basin."""
    cap: float = 0.01
    """Metres at which one observed point's distance to the template stops costing more."""
    flips: bool = True
    """Refine and rank also the winner turned by each of ``turns_of`` its frame (those its
    group does not already forgive)."""
    agreement: float = 1.0
    """Weight of the refined pose's disagreement with the network's coordinates (cm^2, as in
    the search's score), lower than the search's: the network is least sure of the flips and
    turns this step settles, yet without it a box's wrong face fits as well by stretching
    (chosen on validation, docs/pose.md)."""
    iterations: int = 5
    """ICP rounds per candidate (the final fit, ``pose.icp``, runs again on the winner)."""
    points: int = 500
    """At most this many observed points per candidate's ICP and cost: enough to rank (5
    rounds on 500 points did as well on validation as 10 on 1500, at half the time)."""

    def __post_init__(self) -> None:
        if self.candidates < 1 or self.distinct < 0 or self.cap <= 0 or self.agreement < 0:
            raise ValueError(f"re-ranking settings out of range: {self}")
        if self.iterations < 1 or self.points < 3:
            raise ValueError(f"re-ranking settings out of range: {self}")


def explained_cost(observed: np.ndarray, surface: np.ndarray, cap: float) -> float:
    """Mean squared distance (cm^2, each point's capped at ``cap`` m) from the observed points
    (n, 3) to the nearest of a placed template's samples (s, 3)."""
    distance, _ = cKDTree(surface).query(observed, distance_upper_bound=cap)
    return float(np.mean(np.minimum(distance, cap) ** 2) * CM**2)


def flipped(pose: np.ndarray, alpha: np.ndarray, turns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k, 4, 4) poses of ``pose`` turned about its own centre by each of ``turns`` (k, 3, 3)
    and their (k, 3) alpha (each turned axis taking the size of the axis it lands on)."""
    poses = np.repeat(pose[None], len(turns), axis=0)
    poses[:, :3, :3] = pose[:3, :3] @ turns
    sizes = np.abs(np.einsum("kji,j->ki", turns, np.asarray(alpha, dtype=np.float64)))
    return poses, sizes
