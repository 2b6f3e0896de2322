"""Random choices of a scene: which instances, where they drop, how they are lit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from clutter_shape.objects.canonical import axis_spread, frame_rules_hold
from clutter_shape.objects.categories import get_category
from clutter_shape.objects.deformation import Deformation, DeformationConfig, deform_vertices
from clutter_shape.objects.library import ModelMesh, ObjectLibrary, ObjectModel
from clutter_shape.sim.render import Light


@dataclass(frozen=True)
class InstanceSpec:
    model: ObjectModel
    deformation: Deformation
    colour: tuple[float, float, float]
    held_out: bool


def pool_by_category(pool: list[tuple[ObjectModel, bool]]) -> dict[str, list[tuple[ObjectModel, bool]]]:
    """The (model, held-out deformation) entries of a pool, by category."""
    groups: dict[str, list[tuple[ObjectModel, bool]]] = {}
    for entry in pool:
        groups.setdefault(entry[0].category, []).append(entry)
    return groups


def choose_instance(
    rng: np.random.Generator, groups: dict[str, list[tuple[ObjectModel, bool]]]
) -> tuple[ObjectModel, bool]:
    """One (model, held-out deformation) of a pool (``pool_by_category``): a category
    uniformly, then one of its models.

    Drawing the category first keeps a category with one model (mug) as frequent as one
    with seven (cup), which the per-category metrics need. In a mixed library each source
    (``ycb``, ``procedural``, ...) gets an equal share of a category's draws from the pool,
    its models equally; with one source every model is equally likely.
    """
    categories = sorted(groups)
    choices = groups[categories[rng.integers(len(categories))]]
    sources = [model.source for model, _ in choices]
    if len(set(sources)) == 1:
        pick = int(rng.integers(len(choices)))  # one source: every model equally likely
    else:
        per_source = {name: sources.count(name) for name in set(sources)}
        weights = np.array([1.0 / per_source[name] for name in sources]) / len(per_source)
        pick = int(rng.choice(len(choices), p=weights))
    return choices[pick]


def sample_instances(
    rng: np.random.Generator,
    library: ObjectLibrary,
    pool: list[tuple[ObjectModel, bool]],
    count: int,
    deformation: DeformationConfig,
    colour_range: tuple[float, float],
) -> list[InstanceSpec]:
    """Draw ``count`` instances: a model (``choose_instance``), its deformation, its colour.
    Deformations are drawn until the deformed shape keeps the canonical frame's rules
    (frames version 2)."""
    groups = pool_by_category(pool)
    specs = []
    for _ in range(count):
        model, held_out = choose_instance(rng, groups)
        symmetric = get_category(model.category).symmetric
        mesh = library.mesh(model)
        specs.append(
            InstanceSpec(
                model=model,
                deformation=deformation.sample(
                    rng,
                    symmetric=symmetric,
                    held_out=held_out,
                    keeps_frame=lambda d, m=mesh, c=model.category: keeps_frame(c, m, d),
                ),
                colour=tuple(float(c) for c in rng.uniform(*colour_range, size=3)),  # type: ignore[arg-type]
                held_out=held_out,
            )
        )
    return specs


def keeps_frame(category: str, mesh: ModelMesh, deformation: Deformation) -> bool:
    """Whether ``deformation`` of a model's canonical ``mesh`` keeps its frame's rules."""
    deformed, _ = deform_vertices(mesh.vertices, deformation)
    spread = None
    if get_category(category).frame == "principal":
        spread = axis_spread(trimesh.Trimesh(deformed, mesh.faces, process=False))
    return frame_rules_hold(category, deformed.max(axis=0) - deformed.min(axis=0), spread)


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w), uniform over rotations."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def random_light(rng: np.random.Generator) -> Light:
    """A light from a random direction at least 30 degrees above the table."""
    azimuth = rng.uniform(0, 2 * np.pi)
    elevation = np.deg2rad(rng.uniform(30, 90))
    direction = (np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation))
    return Light(direction=tuple(float(d) for d in direction), ambient=float(rng.uniform(0.5, 0.7)))  # type: ignore[arg-type]
