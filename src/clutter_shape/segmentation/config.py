"""Typed configuration of the point segmentation network, its grouping and its training."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class PointNetConfig:
    """Backbone: a kNN point U-Net over a voxel hierarchy of the fused cloud.

    Level 0 is the fused cloud itself (4 mm voxels); each further level pools the previous
    one into coarser voxels, so a fixed k neighbours reach further at every level: the
    coarsest level sees a whole object and its neighbours, which telling a box from a tall
    box or a can from a cup needs.
    """

    voxel_sizes: tuple[float, ...] = (0.012, 0.03, 0.07)
    """Voxel edge of levels 1, 2, 3, metres (level 0: the input points)."""
    channels: tuple[int, ...] = (32, 96, 192, 256)
    """Feature width at levels 0..3."""
    neighbours: tuple[int, ...] = (8, 16, 16, 16)
    """k of the kNN graph at levels 0..3. Level 0 holds most points; k = 8 there costs a
    fifth of k = 16 (the gathered neighbour tensors stop fitting in cache)."""
    embedding: int = 32
    """Width of the per-point embedding exposed to later stages (affinity fusion)."""
    use_normals: bool = False
    """Append PCA normals (from the kNN graph of level 0) to the input features."""

    @property
    def input_channels(self) -> int:
        return 6 + (3 if self.use_normals else 0)  # xyz, rgb (+ normals)


@dataclass(frozen=True)
class GroupingConfig:
    """SoftGroup-style grouping of points shifted by their predicted offsets."""

    score_threshold: float = 0.2
    """A point joins the grouping of every category it scores above this (soft assignment)."""
    link_radius: float = 0.007
    """Points closer than this on the surface may be linked (metres, about 2 voxels) ..."""
    shift_tolerance: float = 0.02
    """... when their shifted positions (point + offset) lie closer than this: two touching
    objects are cut where their points start pointing at different centres."""
    neighbours: int = 8
    """Links considered per point."""
    class_agnostic: bool = True
    """Also group all points regardless of category: the refinement then names them, which
    rescues objects whose per-point scores are spread over several categories."""
    min_points: int = 30
    """Smaller proposals are dropped."""
    min_kept_fraction: float = 0.5
    """A proposal that loses more than half of its points to better-scored ones is dropped."""
    more_scales: tuple[tuple[float, float], ...] = ()
    """Further (link radius, shift tolerance) pairs, metres, grouped as well: their proposals
    join those of ``link_radius`` / ``shift_tolerance`` and the best-scored proposals keep
    their points. With the refiner's predicted IoU in the score, tight and loose groupings
    complement each other (tight ones keep touching objects apart, loose ones keep scattered
    ones whole). Chosen by the tuning (``GroupingTuningConfig.max_scales``)."""
    semantic_weight: float = 0.25
    """With a refiner, a proposal's category blends the refiner's probabilities with the mean
    of the backbone's per-point scores, this weight on the backbone's (geometric mean; 0:
    the refiner alone). With the model shipped two models ago (refiner alone), 0.25 raised
    validation mAP from 45.7 to 48.2 (`data/val`) and from 23.8 to 24.3 (`data_unseen/val`,
    40 scenes). Tuned per model (``GroupingTuningConfig.semantic_weights``): the two models
    since, whose refiners learnt from twice the objects, chose 0."""
    refiner_views: int = 1
    """With a refiner, each proposal is scored in this many views (other point samples,
    turned about z and mirrored) and the answers averaged (``refine.score_proposals``).
    Tuned per model (``GroupingTuningConfig.refiner_views``); files written before it
    score one view."""


@dataclass(frozen=True)
class TrainConfig:
    """Training of the point network (``clutter-shape train segmentation --method point``)."""

    epochs: int = 10
    """A `kinect` cloud holds about 1.7 times the points of an exact one (noise thickens
    surfaces), so an epoch of 300 scenes takes 2.5-3.3 min on 2 CPU cores. Six epochs fit
    README's point command into issue 10's 45 minutes (35.9 min with 40 refiner epochs) but
    lost 4.1-6.3 mean validation mAP against the shipped model's 10 (docs/training.md), so
    the default stays."""
    stretch_range: tuple[float, float] = (0.8, 1.25)
    """Each training scene is stretched by a factor per axis drawn log-uniformly from this
    range (x and y about the workspace centre, z about the table), with its offsets: the
    held-out YCB meshes are deformed by 0.75-1.25, the training ones by 0.85-1.15, and
    unseen procedural shapes leave the training ranges, so centres and categories must
    hold for objects a little longer, wider or taller than any seen. (1, 1) turns it off."""
    scenes_per_step: int = 2
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    offset_weight: float = 1.0
    seed: int = 0
    max_train_scenes: int = 300
    """Use at most this many scenes of the training split (the first ones)."""
    val_scenes: int = 10
    """Scenes of the validation split scored (mAP) after each epoch that validates."""
    validate_every: int = 5
    """Validate the backbone after every this many epochs and after the last (0: the last
    alone). Each validation groups the 10 validation scenes with the untuned grouping and
    the refiner, 8-12 s on 2 CPU cores, and the untuned figure says little (the tuning
    after the epochs picks the grouping): every epoch, it was 1.5-2 min of README's command."""
    compile: bool = True
    """Train the backbone's steps through ``torch.compile`` (``training.compiled``): 0.72 s a
    step against 1.28 s eagerly on 2 CPU cores, the same computation to rounding (the trained
    weights drift apart from an eager run's as rounding does). Falls back to
    eager, with a line saying why, where the compiler does not work (no C++ compiler, say);
    ``train --no-compile`` asks for eager. Not part of what a checkpoint must match."""
    device: str = "cpu"


@dataclass(frozen=True)
class GroupingTuningConfig:
    """The grid of grouping settings ``train segmentation --method point`` scores on the
    validation scenes after the backbone; the best mAP (then AP50) ships in the model.
    Not part of the training settings: a changed grid re-tunes a finished run on resume."""

    link_radii: tuple[float, ...] = (0.004, 0.005, 0.006, 0.007)
    """Metres; the first level's voxel is 4 mm."""
    shift_tolerances: tuple[float, ...] = (0.0075, 0.01, 0.015, 0.02)
    """Metres."""
    min_points: tuple[int, ...] = (30, 60, 100)
    max_scales: int = 3
    """With a refiner, up to this many (link radius, shift tolerance) settings of the grid are
    combined (``GroupingConfig.more_scales``): after the best single setting, the one that
    raises the mean mAP most is added, from the ``scale_candidates`` best-scoring others, for
    as long as it gains at least ``min_scale_gain``. 1 keeps a single setting."""
    scale_candidates: int = 8
    min_scale_gain: float = 0.002
    semantic_weights: tuple[float, ...] = (0.0, 0.25, 0.5)
    """Tried at the chosen grouping (the blend changes only names and scores, not the
    proposals)."""
    refiner_views: tuple[int, ...] = (1, 8)
    """``GroupingConfig.refiner_views`` tried last, at the chosen grouping and weight."""


@dataclass(frozen=True)
class RefineConfig:
    """The proposal classifier (SoftGroup's top-down refinement), see ``segmentation.refine``."""

    points: int = 256
    """Points sampled from each proposal."""
    width: int = 128
    epochs: int = 60
    """With the local geometry, 60 epochs take about 14 min on 2 CPU cores (13.9 s an epoch
    in README's point command). 40 named 81.8% of the whole objects of the exact-depth
    validation scenes right against 92.0% for 60 (the refiner shipped before,
    `benchmarks/refiner_accuracy.py`, docs/training.md)."""
    scale_range: tuple[float, float] = (0.8, 1.25)
    """Each training proposal is stretched by a factor drawn log-uniformly from this range
    per axis (x and y alike half the time), so that an unseen instance a little longer,
    wider or taller than the training ones keeps its category. On the validation scenes of
    unseen instances (`data_unseen`), with the backbone shipped before: whole-instance accuracy
    59.6% -> 61.6% at 30 epochs and 66.7% at 60 (mAP 20.6 -> 23.3); 0.7-1.4 gave 61.6% but
    cost 7 mAP on seen instances. (1, 1) turns it off."""
    local_geometry: int = 16
    """Each point also carries the normal, curvature and linearity of its this many nearest
    proposal points (``refine.local_geometry``; 0: coordinates and height alone, as in files
    written before it). Refiners trained alone on the generator 3 training instances
    (`data/train` and `data_more/train`), scored on whole validation objects: see
    docs/training.md."""
    batch: int = 64
    learning_rate: float = 2e-3
    seed: int = 0


@dataclass(frozen=True)
class PointSegConfig:
    network: PointNetConfig = field(default_factory=PointNetConfig)
    grouping: GroupingConfig = field(default_factory=GroupingConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> PointSegConfig:
        def tuples(d: dict) -> dict:
            return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}

        grouping = tuples(data["grouping"])
        grouping["more_scales"] = tuple(tuple(pair) for pair in grouping.get("more_scales", ()))
        # Files written before the blend named proposals by the refiner alone: they keep doing so.
        grouping.setdefault("semantic_weight", 0.0)
        grouping.setdefault("refiner_views", 1)
        refine = tuples(data.get("refine", {}))
        refine.setdefault("local_geometry", 0)  # refiners written before it see coordinates alone
        return cls(
            network=PointNetConfig(**tuples(data["network"])),
            grouping=GroupingConfig(**grouping),
            refine=RefineConfig(**refine),
        )
