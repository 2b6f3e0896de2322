"""Category templates: the mean shape of a category's training models.

How the mean is taken (``build_template``):

1. Every training model of the category is stretched per axis to the category's mean
   bounding box. Sizes differ a lot inside a category (a tuna can and a coffee can), and
   averaging unaligned shapes would blur thin walls away (cups of different radii have no
   common wall); size is what the box-cage scale alpha restores later anyway.
2. Each stretched model gets a signed distance field on a common grid: unsigned distance
   to dense surface samples (cKDTree), negative inside. Near the surface the sign comes from
   the nearest sample's face normal, farther away from a flood fill of the voxelised surface
   (scan meshes with small holes still fill). Every surface is thickened to a shell of
   ``TemplateConfig.shell`` cells, so walls thinner than a cell stay on the grid.
3. The fields are averaged and the zero level set is extracted by marching cubes
   (scikit-image) on a grid padded with empty cells, which makes the mesh watertight.
4. The largest connected part is kept, simplified with manifold3d (which keeps it
   watertight) to at most
   ``max_vertices`` vertices and re-centred on its bounding box (the canonical origin).

A category with one training model gets that model, remeshed the same way.
``clutter-shape templates`` rebuilds the shipped set; scikit-image and manifold3d
are only needed for that (``pip install clutter-shape[templates]``).

**Variants** (beyond the paper). A category can hold shapes that no box-cage deformation
of one mean reaches: a trigger sprayer's head is far from the mean of plain bottles. A
variant is a second template of the category, the mean of the procedural training
instances of one generator style (``TemplateConfig.variants``), stored under the key
``<category>.<variant>``; the estimator deforms every template of the category and keeps
the one that fits the observed points best (``shape.estimate``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from clutter_shape.atomic_io import atomic_write
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id
from clutter_shape.objects.library import ObjectLibrary
from clutter_shape.shape.config import TemplateConfig, TemplateVariant

SHIPPED_TEMPLATES = Path(__file__).parent / "data" / "templates"
"""Templates of the built-in YCB library (made by ``clutter-shape templates``)."""
INDEX = "templates.json"
VARIANT_SEPARATOR = "."


def template_category(key: str) -> str:
    """The category of a template key (``bottle`` and ``bottle.sprayer`` are both bottles)."""
    return key.split(VARIANT_SEPARATOR, 1)[0]


def template_from_key(key: str, vertices: np.ndarray, faces: np.ndarray) -> Template:
    """The template stored under ``key`` (``<category>[.<variant>]``), with its category
    checked against the known ones."""
    category, _, variant = key.partition(VARIANT_SEPARATOR)
    category_id(category)
    return Template(category, np.asarray(vertices, np.float32), np.asarray(faces, np.int64), variant)


@dataclass(frozen=True, eq=False)
class Template:
    """A category's template mesh in the canonical frame (metres)."""

    category: str
    vertices: np.ndarray
    """(n, 3) float32, bounding box centred on the origin."""
    faces: np.ndarray
    """(m, 3) int64."""
    variant: str = ""
    """Empty for the category's main template (its mean training shape), else the variant's name."""

    @property
    def key(self) -> str:
        """The template's name in template sets and model files: ``<category>[.<variant>]``."""
        return f"{self.category}{VARIANT_SEPARATOR}{self.variant}" if self.variant else self.category

    @property
    def extent(self) -> np.ndarray:
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    @property
    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _signed_distance(
    mesh: trimesh.Trimesh, grid: np.ndarray, shape: tuple[int, int, int], cell: float, config: TemplateConfig
) -> np.ndarray:
    """(G,) signed distance of the grid points to ``mesh``, thickened to a shell."""
    samples, face_index = trimesh.sample.sample_surface(mesh, config.surface_samples, seed=config.seed)
    normals = np.asarray(mesh.face_normals)[face_index]
    distance, nearest = cKDTree(samples).query(grid, workers=-1)
    near = distance < 2.0 * cell
    inside_near = np.einsum("ij,ij->i", grid - samples[nearest], normals[nearest]) < 0
    shell = (distance < cell).reshape(shape)
    interior = (ndimage.binary_fill_holes(shell) & ~shell).reshape(-1)
    inside = np.where(near, inside_near, interior)
    signed = np.where(inside, -distance, distance)
    return np.minimum(signed, distance - config.shell * cell)


def _largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Marching cubes leaves specks of a few vertices where the averaged field grazes zero."""
    parts = mesh.split(only_watertight=False)
    return max(parts, key=lambda part: len(part.vertices)) if len(parts) > 1 else mesh


def _decimate(mesh: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """Simplify to at most ``max_vertices`` with manifold3d, which keeps the mesh watertight
    (quadric edge collapse as in fast-simplification pinches edges at sharp rims). The
    smallest tolerance that fits is taken."""
    import manifold3d

    if len(mesh.vertices) <= max_vertices:
        return mesh
    solid = manifold3d.Manifold(
        manifold3d.Mesh(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))
    )
    for tolerance in 1e-5 * 1.2 ** np.arange(40):  # vertex count is not monotonic in it: scan upwards
        out = solid.simplify(float(tolerance)).to_mesh()
        candidate = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)
        if 0 < len(candidate.vertices) <= max_vertices and candidate.is_watertight:
            return candidate
    raise ClutterShapeError(f"could not simplify a template to {max_vertices} watertight vertices")


HALF_TURNS = {"x": (1, 2), "y": (0, 2), "z": (0, 1)}
"""The half turn about each frame axis, as the two axes it reverses: on a centred grid, a
field turned by it is the field reversed along those two grid axes."""
ALIGN_PASSES = 2
TURN_SAMPLES = 20_000
TURN_TOLERANCE = 0.003
"""Metres: a forgiven half turn counts as a distinct pose of a template when the turned
surface lies this far from the surface on average (20k samples). Sampling alone gives about
1-1.8 mm on the shipped templates; a sprayer's head or a banana's stem gives over 5 mm
(``python benchmarks/template_turns.py``)."""


def half_turns_of(category: str, extent: np.ndarray) -> list[tuple[int, ...]]:
    """The half turns about the frame's axes (as axes to reverse, ``()`` the identity, first)
    that the category's symmetry group forgives: the poses a template may take without
    changing what the estimator and the metrics call its frame. A mug's handle counts as
    seen (its group is ``none``)."""
    from clutter_shape.objects.symmetry import TURN_X, TURN_Y, TURN_Z, instance_group

    group = instance_group(category, extent, handle_visible=True)
    turns = {"x": TURN_X, "y": TURN_Y, "z": TURN_Z}
    forgiven = [HALF_TURNS[a] for a, turn in turns.items() if float(group.rotation_error(turn, np.eye(3))) < 1e-6]
    return [(), *forgiven]


def turn_signs(axes: tuple[int, ...]) -> np.ndarray:
    """(3,) float64: the half turn reversing ``axes`` as the diagonal of its rotation matrix."""
    signs = np.ones(3)
    signs[list(axes)] = -1.0
    return signs


def turn_distances(template: Template) -> list[tuple[np.ndarray, float]]:
    """Each half turn that the template's group forgives, other than the identity, as its
    diagonal (3,), with the mean distance (m) from the turned surface to the surface
    (``TURN_SAMPLES`` samples): how far the turn moves what the template looks like."""
    turns = [turn_signs(axes) for axes in half_turns_of(template.category, template.extent)[1:]]
    if not turns:
        return []
    points = trimesh.sample.sample_surface(template.mesh, TURN_SAMPLES, seed=0)[0]
    tree = cKDTree(points)
    return [(turn, float(tree.query(points * turn)[0].mean())) for turn in turns]


def distinct_turns(template: Template) -> np.ndarray:
    """(k, 3) diagonals of the forgiven half turns under which ``template`` looks different
    (``TURN_TOLERANCE``), the identity first: the template poses worth trying against an
    instance whose frame the group leaves free (which way a sprayer's head points)."""
    moved = [turn for turn, distance in turn_distances(template) if distance > TURN_TOLERANCE]
    return np.stack([np.ones(3), *moved])


def aligned_by_group(fields: list[np.ndarray], weights: np.ndarray, flips: list[tuple[int, ...]]) -> list[np.ndarray]:
    """Each signed-distance field turned by the forgiven half turn (``flips``) that brings it
    closest (L2) to the weighted mean of the others.

    The frame rules fix the axes but leave some senses free: a trigger sprayer's head may
    point to +x or to -x, both the same pose under the bottle's group. Averaged as they come,
    heads on both sides blur into a plain bottle; turned to agree first, they keep one head.
    A greedy pass against the running mean, then passes against the mean of all the others."""
    weights = np.asarray(weights, dtype=np.float64)
    if len(flips) == 1 or len(fields) == 1:
        return list(fields)
    options = [[np.flip(f, axis=axes) if axes else f for axes in flips] for f in fields]
    choice = [0] * len(fields)
    total = np.zeros_like(fields[0])
    for i, candidates in enumerate(options):
        if i:
            reference = total / weights[:i].sum()
            choice[i] = int(np.argmin([np.square(c - reference).sum() for c in candidates]))
        total += weights[i] * candidates[choice[i]]
    for _ in range(ALIGN_PASSES - 1):
        for i, candidates in enumerate(options):
            rest = total - weights[i] * candidates[choice[i]]
            reference = rest / (weights.sum() - weights[i])
            choice[i] = int(np.argmin([np.square(c - reference).sum() for c in candidates]))
            total = rest + weights[i] * candidates[choice[i]]
    return [candidates[k] for candidates, k in zip(options, choice, strict=True)]


def build_template(
    category: str,
    meshes: list[trimesh.Trimesh],
    config: TemplateConfig | None = None,
    weights: list[float] | None = None,
) -> Template:
    """The mean shape of ``meshes`` (canonical frames, bounding boxes centred), see module doc.

    ``weights`` are the models' shares of the category's draws (a mixed library gives its
    YCB and procedural sources half each), so the template is the mean of the shapes
    training actually sees; equal weights give the plain mean."""
    from skimage.measure import marching_cubes

    config = config or TemplateConfig()
    if not meshes:
        raise ClutterShapeError(f"category {category!r} has no training models to build a template from")
    extents = np.array([m.extents for m in meshes])
    share = None if weights is None or len(set(weights)) == 1 else np.asarray(weights, dtype=np.float64)
    mean_extent = extents.mean(axis=0) if share is None else np.average(extents, axis=0, weights=share)
    cell = float(mean_extent.max()) / config.grid
    pad = 3 + int(np.ceil(config.shell))
    counts = np.ceil(mean_extent / cell).astype(int) + 2 * pad
    origin = -0.5 * (counts - 1) * cell
    axes = [origin[i] + cell * np.arange(counts[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    shape = tuple(int(c) for c in counts)
    fields = []
    for mesh in meshes:
        centred = np.asarray(mesh.vertices) - 0.5 * (mesh.bounds[0] + mesh.bounds[1])
        stretched = trimesh.Trimesh(centred * (mean_extent / mesh.extents), mesh.faces, process=False)
        fields.append(_signed_distance(stretched, grid, shape, cell, config).reshape(shape))
    share = np.ones(len(meshes)) if share is None else share
    field = np.average(aligned_by_group(fields, share, half_turns_of(category, mean_extent)), axis=0, weights=share)
    field[[0, -1], :, :] = field[:, [0, -1], :] = field[:, :, [0, -1]] = cell  # closed surfaces only
    vertices, faces, _, _ = marching_cubes(field, level=0.0, spacing=(cell, cell, cell))
    mesh = _decimate(_largest_component(trimesh.Trimesh(vertices + origin, faces, process=True)), config.max_vertices)
    mesh.fix_normals()
    vertices = np.asarray(mesh.vertices) - 0.5 * (mesh.bounds[0] + mesh.bounds[1])
    return Template(category, vertices.astype(np.float32), np.asarray(mesh.faces, dtype=np.int64))


def _draw_shares(models: list) -> list[float]:
    """Each model's share of its category's training draws: every source of a mixed
    library an equal part, its models equally (as ``sim.sampling`` draws them)."""
    counts: dict[str, int] = {}
    for model in models:
        counts[model.source] = counts.get(model.source, 0) + 1
    return [1.0 / counts[m.source] / len(counts) for m in models]


def build_templates(
    library: ObjectLibrary, config: TemplateConfig | None = None, categories: list[str] | None = None
) -> tuple[dict[str, Template], dict[str, list[str]]]:
    """Templates of every category with training models, and the model names behind each."""
    sources: dict[str, list[str]] = {}
    templates: dict[str, Template] = {}
    for name in categories or CATEGORY_NAMES:
        models = [m for m in library.models if m.category == name and m.split in ("train", "both")]
        if not models:
            continue
        meshes = [library.mesh(m).trimesh for m in models]
        templates[name] = build_template(name, meshes, config, _draw_shares(models))
        sources[name] = [m.name for m in models]
    if not templates:
        raise ClutterShapeError(f"library {library.name!r} has no training models")
    return templates, sources


def variant_models(library: ObjectLibrary, variant: TemplateVariant) -> list:
    """The procedural training models of ``library`` that a variant averages."""
    return [
        m
        for m in library.models
        if m.split in ("train", "both")
        and m.procedural is not None
        and variant.matches(m.category, m.procedural.params)
    ]


def build_variant_templates(
    config: TemplateConfig | None = None, categories: list[str] | None = None
) -> tuple[dict[str, Template], dict[str, list[str]]]:
    """The variant templates of ``config`` (of ``categories`` only, when given), each the
    mean of its procedural training instances of the built-in procedural library."""
    from clutter_shape.objects.library import load_library

    config = config or TemplateConfig()
    library = load_library("procedural")
    templates: dict[str, Template] = {}
    sources: dict[str, list[str]] = {}
    for variant in config.variants:
        if categories and variant.category not in categories:
            continue
        models = variant_models(library, variant)
        if not models:
            raise ClutterShapeError(
                f"template variant {variant.key}: no procedural training model has "
                f"{variant.parameter} = {variant.value:g}"
            )
        mean = build_template(variant.category, [library.mesh(m).trimesh for m in models], config)
        template = Template(variant.category, mean.vertices, mean.faces, variant.name)
        templates[template.key] = template
        sources[template.key] = [m.name for m in models]
    return templates, sources


def save_templates(folder: Path, templates: dict[str, Template], info: dict) -> None:
    """``<category>.ply`` per template and ``templates.json`` (provenance, sizes). Other
    categories already in ``folder`` are kept, so one category can be rebuilt alone."""
    folder.mkdir(parents=True, exist_ok=True)
    index = {"format": "clutter-shape-templates/1", **info, "templates": {}}
    try:  # templates of categories not rebuilt now stay in the index
        previous = json.loads((folder / INDEX).read_text())
        index["templates"] = {k: v for k, v in previous["templates"].items() if k not in templates}
        index["sources"] = {**previous.get("sources", {}), **info.get("sources", {})}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    for name, template in templates.items():  # name: the template's key
        with atomic_write(folder / f"{name}.ply") as handle:
            handle.write(template.mesh.export(file_type="ply"))
        index["templates"][name] = {
            "file": f"{name}.ply",
            "vertices": len(template.vertices),
            "faces": len(template.faces),
            "extent": [round(float(e), 6) for e in template.extent],
            "watertight": bool(template.mesh.is_watertight),
        }
    with atomic_write(folder / INDEX) as handle:
        handle.write((json.dumps(index, indent=1) + "\n").encode())


def load_templates(folder: Path | None = None) -> dict[str, Template]:
    """Templates saved by ``save_templates`` (default: the shipped ones), by key."""
    folder = Path(folder) if folder is not None else SHIPPED_TEMPLATES
    try:
        index = json.loads((folder / INDEX).read_text())
        entries = index["templates"]
    except FileNotFoundError:
        raise ClutterShapeError(f"no templates at {folder} (missing {INDEX})") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ClutterShapeError(f"{folder / INDEX} is not a template index: {exc}") from None
    templates = {}
    if not isinstance(entries, dict):
        raise ClutterShapeError(f"{folder / INDEX}: 'templates' must map categories to files")
    for name, entry in entries.items():
        category_id(template_category(name))
        try:
            path = folder / entry["file"]
        except (KeyError, TypeError):
            raise ClutterShapeError(f"{folder / INDEX}: template {name!r} names no file") from None
        try:
            mesh = trimesh.load(path, file_type="ply", process=False, force="mesh")
        except Exception as exc:  # trimesh raises many kinds for damaged files
            raise ClutterShapeError(f"cannot read template {path}: {str(exc).splitlines()[0][:200]}") from None
        if len(mesh.faces) == 0:
            raise ClutterShapeError(f"template {path} has no triangles")
        templates[name] = template_from_key(name, mesh.vertices, mesh.faces)
    return templates


def template_info(config: TemplateConfig, sources: dict[str, list[str]], library: ObjectLibrary) -> dict:
    return {"library": {"name": library.name, "version": library.version}, "config": asdict(config), "sources": sources}
