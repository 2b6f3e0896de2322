"""Settings of the shape-estimation stage, one dataclass per step (one place per default)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from clutter_shape.config_json import JsonSettings

DeformMode = Literal["full", "scale", "surface", "none"]
DEFORM_MODES: tuple[DeformMode, ...] = ("full", "scale", "surface", "none")
"""``full`` = F_sur o F_sca (the paper's method), ``scale`` = F_sca only, ``surface`` = F_sur only,
``none`` = the undeformed template (Table I rows Ours, Scale-only, Surface-only, None)."""


@dataclass(frozen=True)
class TemplateVariant:
    """A second template of a category: the mean of the procedural training instances whose
    generator parameter ``parameter`` equals ``value`` (``shape.templates``)."""

    category: str
    name: str
    parameter: str
    value: float

    @property
    def key(self) -> str:
        """The variant's template key, ``<category>.<name>``."""
        return f"{self.category}.{self.name}"

    def matches(self, category: str, params: dict[str, float] | None) -> bool:
        """Whether a model of ``category`` with these procedural parameters is of this kind."""
        return category == self.category and params is not None and params.get(self.parameter) == self.value


@dataclass(frozen=True)
class TemplateConfig:
    """How a category template (the mean training shape) is built, see ``shape.templates``."""

    grid: int = 64
    """Signed-distance grid cells along the longest side of the category's mean box."""
    surface_samples: int = 100_000
    """Points sampled on each training mesh to compute distances (about 0.3 mm apart on a can)."""
    shell: float = 0.6
    """Every surface is thickened to a shell of +-shell cells, so thin walls (cups, bowls)
    survive the grid. It inflates solids by the same amount (about 0.6 mm)."""
    max_vertices: int = 2000
    seed: int = 0
    variants: tuple[TemplateVariant, ...] = (TemplateVariant("bottle", "sprayer", "style", 2.0),)
    """Trigger-spray bottles (procedural bottle style 2): no box-cage deformation of the mean
    plain bottle grows a sprayer's head and trigger."""


@dataclass(frozen=True)
class RegressorConfig(JsonSettings):
    """The 3D-GCN regressor (``shape.regressor``)."""

    input_points: int = 256
    """Points of the partial cloud the network sees (sampled with replacement if fewer)."""
    template_points: int = 128
    """Template vertices fed beside the partial cloud (farthest-point subset)."""
    neighbours: int = 10
    supports: int = 3
    """Support directions per 3D-GCN kernel (Lin et al. use 1-7)."""
    channels: tuple[int, ...] = (48, 96, 192)
    pool_ratio: int = 4
    """Each 3D-GCN max-pool keeps one point in this many."""
    head_width: int = 256
    scale_range: tuple[float, float] = (1 / 3, 3.0)
    """Bounds of each alpha. Templates are category means, so an instance can be far from
    its template (boxes range from 2 to 11 cm in height). alpha = exp(lo + (hi - lo) sigmoid(x)) in log
    space, so an untrained head (x = 0) gives alpha = 1 for this symmetric range."""
    surface_range: float = 0.5
    """|eps| at most this."""


@dataclass(frozen=True)
class ShapeTrainConfig(JsonSettings):
    """Training of the regressor on partial instance clouds of simulated scenes."""

    epochs: int = 16
    batch_size: int = 32
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    max_train_scenes: int = 300
    val_scenes: int = 10
    min_points: int = 20
    """Instances with fewer observed points are not trained on (``estimate`` skips them too)."""
    loss_points: int = 512
    """Points sampled on the deformed template and on the true shape for the training chamfer."""
    augment_scale: tuple[float, float] = (0.8, 1.25)
    """Random per-axis stretch applied to a partial cloud and its true shape alike, so the
    network sees sizes beyond the training instances' deformation range."""
    augment_surface: float = 0.15
    """Random F_sur (|eps| up to this) applied to a partial cloud and its true shape alike: without
    it the network sees little eps variation and shrinks its eps towards zero."""
    augment_jitter: float = 0.001
    """Gaussian noise (m) on the observed points."""
    augment_yaw: float = 0.05
    """Pose noise: rotation about z (rad, std) of the observed points; symmetric categories
    get a uniform rotation instead (their yaw is meaningless)."""
    augment_shift: float = 0.003
    """Pose noise: translation (m, std) of the observed points."""
    seed: int = 0
    device: str = "cpu"


@dataclass(frozen=True)
class RefineFitConfig:
    """Test-time fitting of the head's parameters to the observed points (``shape.refine``)."""

    steps: int = 8
    """Adam steps; 0 keeps the network's estimate as it is."""
    learning_rate: float = 0.04
    prior: float = 1.0
    """Weight of the squared distance (log alpha, eps) from the network's estimate, against the
    mean squared point-to-surface distance in cm^2."""
    samples: int = 256
    """Surface points per step."""
    seed: int = 0


@dataclass(frozen=True)
class TemplateChoiceConfig:
    """How ``estimate`` picks among a category's templates (``shape.refine.template_fit``)."""

    variants: bool = True
    """False: every category keeps its main template (``estimate --no-variants``)."""
    weight: float = 1.0
    """Weight of the capped surface -> observed term against the observed -> surface term."""
    cap: float = 0.01
    """Surface points farther than this (m) from every observed point count as this far: the
    unseen side of an object is far from the observation whichever template is right."""
    seed: int = 0


@dataclass(frozen=True)
class SurfaceFitConfig:
    """Moving the deformed template's vertices onto the observed points (``shape.surface_fit``)."""

    enabled: bool = True
    """False: the template as the box cage and surface factor leave it (``estimate --no-surface-fit``)."""
    radius: float = 0.02
    """Observed points farther than this (m) from every template vertex pull nothing. Chosen
    on the validation scenes with the other three (docs/shape-estimation.md): 5 mm and 1 cm
    reach too few of a wrong template's vertices, 3 cm starts to pull on what is not there."""
    count_cap: float = 4.0
    """A vertex that explains this many observed points has full weight; fewer, less."""
    smoothness: float = 0.5
    """lambda: weight of the mesh Laplacian (neighbouring vertices move alike, which also
    averages the sensor's noise); 0 follows every point, 2 and more smooth real detail away."""
    decay: float = 0.001
    """mu: how strongly an offset fades towards zero away from the observations (above 0, so
    a region no point reaches has a defined offset)."""

    def __post_init__(self) -> None:
        finite = all(math.isfinite(v) for v in (self.radius, self.count_cap, self.smoothness, self.decay))
        if not (finite and min(self.radius, self.count_cap, self.decay) > 0 and self.smoothness >= 0):
            raise ValueError(
                f"surface fit needs finite settings, radius, count_cap and decay above 0, smoothness >= 0: {self}"
            )


@dataclass(frozen=True)
class EstimateConfig:
    """Settings of ``estimate``."""

    min_points: int = 20
    """Instances with fewer observed points are skipped (with a warning, counted in objects.json)."""
    shape_points: int = 4096
    """Points written to shapes/<id>.ply (the spec asks for at least 2048)."""
    seed: int = 0
    refine: RefineFitConfig = field(default_factory=RefineFitConfig)
    choice: TemplateChoiceConfig = field(default_factory=TemplateChoiceConfig)
    surface_fit: SurfaceFitConfig = field(default_factory=SurfaceFitConfig)


@dataclass(frozen=True)
class ShapeConfig:
    """Everything a shape model file records."""

    regressor: RegressorConfig = field(default_factory=RegressorConfig)
    train: ShapeTrainConfig = field(default_factory=ShapeTrainConfig)
