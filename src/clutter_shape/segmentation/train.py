"""Training the point network: semantic cross-entropy plus offset regression (SoftGroup's
point-wise losses), validation mAP after every epoch. Three stages of the training engine
(checkpoints and resume): the proposal refiner once, the backbone in epochs, then the
grouping's link radius, shift tolerance and minimum size tuned on the validation scenes,
further scales added to it greedily, and the semantic weight.

The grouping settings are tuned, not fixed, because they follow the sensor: with exact
depth an object's surface is one voxel thick and offsets are clean, so loose links work;
with Kinect-like noise surfaces thicken, flying pixels bridge neighbours and the predicted
centres scatter, and only tight links keep touching objects apart (on kinect validation
scenes the hand-set 7 mm / 2 cm gave 27.9 mAP, 5 mm / 1 cm 50.0)."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from clutter_shape.dataset.cloud import CloudSample, load_samples
from clutter_shape.evaluation.segmentation_ap import SceneInstances, segmentation_ap
from clutter_shape.geometry.transforms import MIRROR_X, rotation_z
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.augment import is_identity, stretch_factors
from clutter_shape.segmentation.config import GroupingTuningConfig, PointSegConfig, TrainConfig
from clutter_shape.segmentation.grouping import proposals
from clutter_shape.segmentation.hierarchy import Hierarchy, build_hierarchy, concatenate
from clutter_shape.segmentation.model_io import save_model
from clutter_shape.segmentation.pointnet import PointSegNet, estimate_normals, hierarchy_tensors, input_features
from clutter_shape.segmentation.predict import PointOutputs, instances_from_outputs, instances_from_proposals
from clutter_shape.segmentation.refine import ProposalExamples, ProposalNet, score_proposals, train_refiner
from clutter_shape.training import Batch, Epochs, Fit, Once, Run, fit
from clutter_shape.training.tuning import tuning_row


class _Prepared:
    """A sample with its hierarchy and targets, built once."""

    def __init__(self, sample: CloudSample, config: PointSegConfig):
        net = config.network
        self.sample = sample
        self.hierarchy = build_hierarchy(sample.points, net.voxel_sizes, net.neighbours)
        self.normals = estimate_normals(sample.points, self.hierarchy.neighbours[0]) if net.use_normals else None
        self.semantic = sample.semantic
        self.offsets = sample.centre_offsets


def _batch(
    items: list[_Prepared], rng: np.random.Generator | None, stretch_range: tuple[float, float] = (1.0, 1.0)
) -> tuple[np.ndarray, Hierarchy, np.ndarray, np.ndarray]:
    """Features, hierarchy, semantic and offset targets of several scenes, augmented when
    ``rng`` is given: rotation about z, mirror, colour jitter and a per-axis stretch within
    ``stretch_range``. The hierarchy's neighbour lists are kept: a rotation leaves them
    exact, a stretch of a few tens of percent leaves them near enough."""
    features, hierarchies, semantics, offsets = [], [], [], []
    for item in items:
        transform = np.eye(3)
        if rng is not None:
            transform = rotation_z(rng.uniform(0, 2 * np.pi))
            if rng.integers(2):
                transform = transform @ MIRROR_X
        colors = item.sample.colors.astype(np.float32)
        if rng is not None:
            colors = np.clip(colors * rng.uniform(0.8, 1.2, 3) + rng.normal(0, 8, 3), 0, 255)
            if not is_identity(stretch_range):
                transform = np.diag(stretch_factors(rng, stretch_range)) @ transform  # the table stays at z = 0
        points = item.sample.points @ transform.T.astype(np.float32)
        normals = None
        if item.normals is not None:  # normals map by the inverse transpose
            normals = item.normals @ np.linalg.inv(transform).astype(np.float32)
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-9)
        features.append(input_features(points, colors, normals))
        hierarchies.append(
            Hierarchy(
                points=[(p @ transform.T).astype(np.float32) for p in item.hierarchy.points],
                neighbours=item.hierarchy.neighbours,
                parents=item.hierarchy.parents,
            )
        )
        semantics.append(item.semantic)
        offsets.append((item.offsets @ transform.T).astype(np.float32))
    return np.concatenate(features), concatenate(hierarchies), np.concatenate(semantics), np.concatenate(offsets)


def point_losses(
    outputs: dict[str, torch.Tensor], semantic: torch.Tensor, offsets: torch.Tensor, offset_weight: float
) -> dict[str, torch.Tensor]:
    """Cross-entropy on labelled points; L1 and direction (cosine) losses on offsets."""
    labelled = semantic >= 0
    if not torch.any(labelled):
        zero = outputs["semantic"].sum() * 0.0
        return {"total": zero, "semantic": zero, "offset": zero, "direction": zero}
    ce = F.cross_entropy(outputs["semantic"][labelled], semantic[labelled])
    predicted, target = outputs["offset"][labelled], offsets[labelled]
    l1 = (predicted - target).abs().sum(dim=1).mean() / 0.1  # in units of 10 cm
    direction = -(F.normalize(predicted, dim=1, eps=1e-6) * F.normalize(target, dim=1, eps=1e-6)).sum(dim=1).mean()
    return {"total": ce + offset_weight * (l1 + direction), "semantic": ce, "offset": l1, "direction": direction}


def validation_ap(
    network: PointSegNet, refiner: ProposalNet | None, config: PointSegConfig, items: list[_Prepared], device: str
) -> dict:
    """mAP / AP25 / AP50 (0..1) of the full method on prepared validation scenes."""
    result = _grouped_ap(items, validation_outputs(network, items, device), config, refiner, device)
    return {"mAP": result.mAP, "AP25": result.AP25, "AP50": result.AP50}


@torch.no_grad()
def validation_outputs(network: PointSegNet, items: list[_Prepared], device: str) -> list[PointOutputs]:
    """The network's per-point outputs on prepared scenes (no augmentation)."""
    outputs = []
    for item in items:
        features, hierarchy, _, _ = _batch([item], None)
        out = network(torch.from_numpy(features).to(device), hierarchy_tensors(hierarchy, device))
        outputs.append(
            PointOutputs(
                torch.softmax(out["semantic"], 1).cpu().numpy(),
                out["offset"].cpu().numpy(),
                out["embedding"].cpu().numpy(),
            )
        )
    return outputs


def _grouped_ap(
    items: list[_Prepared],
    outputs: list[PointOutputs],
    config: PointSegConfig,
    refiner: ProposalNet | None,
    device: str,
    grouped: list[Grouped] | None = None,
):
    """Segmentation AP of the full method on prepared scenes; ``grouped``: each scene's
    proposals under ``config.grouping`` and the refiner's answers for them, when the
    tuning has them already (``_ProposalCache``)."""
    scenes = []
    for k, (item, out) in enumerate(zip(items, outputs, strict=True)):
        points = item.sample.points
        if grouped is None:
            found = instances_from_outputs(points, out.offsets, out.probabilities, config, refiner, device)
        else:
            kept, scored = grouped[k]
            found = instances_from_proposals(points, out.probabilities, kept, config, refiner, device, scored)
        scenes.append(
            SceneInstances(
                item.sample.instance, item.sample.instance_category, found.instance, found.category, found.score
            )
        )
    return segmentation_ap(scenes, CATEGORY_NAMES)


Proposals = list[tuple[float, int, np.ndarray]]
"""A scene's proposals as ``grouping.proposals`` gives them: (score, category, point indices)."""
Grouped = tuple[Proposals, tuple[np.ndarray, np.ndarray] | None]
"""A scene's proposals and, with a refiner, its answers for them (``score_proposals``)."""


class _ProposalCache:
    """The tuning's groupings and the refiner's answers, each computed once per scene. The
    proposals of one (link radius, shift tolerance) are grouped at the grid's smallest
    minimum size and filtered for larger ones (a component is the same whatever the
    minimum; only whether it is kept changes), and a setting of several scales takes each
    scale's list in turn, as ``grouping.proposals`` does: the same proposals in the same
    order as grouping every setting from scratch. The refiner scores each scale's list once
    per number of views, and a setting takes the answers of the proposals it keeps: each
    proposal draws its sample from its own seed (``refine.proposal_rng``), so the answers
    are those of scoring the setting's list from scratch, to the rounding of a batch of
    another size. ``keep`` drops the scales no later stage asks for: while it scores the
    grid, ``tune_grouping`` holds the pairs the scale search may take (``_contenders``),
    so the search groups and scores nothing again, then the chosen setting's."""

    def __init__(
        self,
        sets: list[list[_Prepared]],
        outputs: list[list[PointOutputs]],
        config: PointSegConfig,
        smallest: int,
        refiner: ProposalNet | None = None,
        device: str = "cpu",
    ):
        self.sets, self.outputs, self.smallest = sets, outputs, smallest
        self.grouping = replace(config.grouping, more_scales=(), min_points=smallest)
        self.refiner, self.device, self.sample_points = refiner, device, config.refine.points
        self.scales: dict[tuple[float, float], list[list[Proposals]]] = {}
        self.answers: dict[tuple[tuple[float, float], int], list[list[tuple[np.ndarray, np.ndarray]]]] = {}

    def _scale(self, pair: tuple[float, float]) -> list[list[Proposals]]:
        if pair not in self.scales:
            grouping = replace(self.grouping, link_radius=pair[0], shift_tolerance=pair[1])
            self.scales[pair] = [
                [
                    proposals(item.sample.points, out.offsets, out.probabilities, grouping)
                    for item, out in zip(items, outs, strict=True)
                ]
                for items, outs in zip(self.sets, self.outputs, strict=True)
            ]
        return self.scales[pair]

    def _answers(self, pair: tuple[float, float], views: int) -> list[list[tuple[np.ndarray, np.ndarray]]]:
        if (pair, views) not in self.answers:
            self.answers[pair, views] = [
                [
                    score_proposals(
                        self.refiner,
                        item.sample.points,
                        [m for _, _, m in found],
                        self.sample_points,
                        self.device,
                        views,
                    )
                    for item, found in zip(items, scale, strict=True)
                ]
                for items, scale in zip(self.sets, self._scale(pair), strict=True)
            ]
        return self.answers[pair, views]

    def grouped(self, settings: dict) -> list[list[Grouped]]:
        """Per set, per scene: the proposals of these grouping settings, and with a refiner
        its answers for them in ``settings["refiner_views"]`` views (default: the given
        config's, as ``tune_grouping`` scores a setting that does not name them)."""
        pairs = _scale_pairs(settings)
        minimum = settings["min_points"]
        if minimum < self.smallest:
            raise ValueError(f"min_points {minimum} is below the cache's {self.smallest}")
        per_scale = [self._scale(pair) for pair in pairs]
        views = settings.get("refiner_views", self.grouping.refiner_views)
        answers = [self._answers(pair, views) for pair in pairs] if self.refiner is not None else None
        return [
            [self._scene(per_scale, answers, s, k, minimum) for k in range(len(self.sets[s]))]
            for s in range(len(self.sets))
        ]

    @staticmethod
    def _scene(per_scale: list, answers: list | None, s: int, k: int, minimum: int) -> Grouped:
        """Scene ``k`` of set ``s``: each scale's proposals of at least ``minimum`` points in
        turn, and the refiner's answers for them."""
        kept = [np.array([len(p[2]) >= minimum for p in scale[s][k]], bool) for scale in per_scale]
        found = [
            p
            for scale, keep in zip(per_scale, kept, strict=True)
            for p, ok in zip(scale[s][k], keep, strict=True)
            if ok
        ]
        if answers is None:
            return found, None
        refined = [a[s][k][0][keep] for a, keep in zip(answers, kept, strict=True)]
        iou = [a[s][k][1][keep] for a, keep in zip(answers, kept, strict=True)]
        return found, (np.concatenate(refined), np.concatenate(iou))

    def keep(self, pairs: list[tuple[float, float]]) -> None:
        for pair in [p for p in self.scales if p not in pairs]:
            del self.scales[pair]
        for key in [key for key in self.answers if key[0] not in pairs]:
            del self.answers[key]


def grouping_name(settings: dict) -> str:
    """A tuning table row's name: its grouping, the extra scales (link / shift), the weight."""
    key = (
        f"link {1000 * settings['link_radius']:g} mm, shift {1000 * settings['shift_tolerance']:g} mm, "
        f"min {settings['min_points']} points"
    )
    key += "".join(f" + {1000 * link:g}/{1000 * shift:g} mm" for link, shift in settings.get("more_scales", ()))
    weight = settings.get("semantic_weight")
    key = key if weight is None else f"{key}, semantic weight {weight:g}"
    views = settings.get("refiner_views")
    return key if views is None else f"{key}, {views} refiner views"


def tune_grouping(
    network: PointSegNet,
    refiner: ProposalNet | None,
    config: PointSegConfig,
    grid: GroupingTuningConfig,
    sets: list[list[_Prepared]],
    device: str,
    say,
) -> tuple[dict, dict]:
    """The link radius, shift tolerance and minimum proposal size of ``grid`` with the best
    mean mAP (then AP50) over the validation ``sets`` (the network runs once per scene), then
    (with a refiner) more scales added to it greedily, then the semantic weight and the
    refiner's views at that grouping. Returns the chosen grouping settings and the mAP and AP50 of every combination
    tried (with the mAP of each set), each under its ``grouping_name``."""
    outputs = [validation_outputs(network, items, device) for items in sets]
    results = {}
    # A single setting is one scale, whatever scales the given config carries.
    config = replace(config, grouping=replace(config.grouping, more_scales=()))

    cache = _ProposalCache(sets, outputs, config, min(grid.min_points), refiner, device)

    def score(settings: dict) -> tuple[tuple[float, float], dict]:
        tried = replace(config, grouping=replace(config.grouping, **settings))
        grouped = cache.grouped(settings)
        per_set = [
            _grouped_ap(items, out, tried, refiner, device, found)
            for items, out, found in zip(sets, outputs, grouped, strict=True)
        ]
        key = grouping_name(settings)
        results[key], row = tuning_row(key, settings, per_set, say)
        return row, settings

    singles = []
    for link, shift in itertools.product(grid.link_radii, grid.shift_tolerances):
        singles += [score({"link_radius": link, "shift_tolerance": shift, "min_points": n}) for n in grid.min_points]
        # Each (link, shift) is grouped and scored once; the scale search takes its candidates
        # from the contenders, and without it no pair is asked for again.
        cache.keep(_contenders(singles, grid) if refiner is not None and grid.max_scales > 1 else [])
    best = max(singles, key=lambda row: row[0])
    if refiner is not None and grid.max_scales > 1:
        best = _add_scales(best, singles, grid, score)
    cache.keep(_scale_pairs(best[1]))  # the last stages regroup nothing
    # The last stages change only the proposals' names and scores: each tries its values at
    # the grouping chosen so far.
    for name, values in (("semantic_weight", grid.semantic_weights), ("refiner_views", grid.refiner_views)):
        if refiner is not None and values:
            best = max((score({**best[1], name: v}) for v in values), key=lambda row: row[0])
    return dict(best[1]), results


def _scale_pair(settings: dict) -> tuple[float, float]:
    return settings["link_radius"], settings["shift_tolerance"]


def _scale_pairs(settings: dict) -> list[tuple[float, float]]:
    """Every (link, shift) a setting groups at: its own, then its ``more_scales``."""
    return [_scale_pair(settings), *(tuple(pair) for pair in settings.get("more_scales", ()))]


def _ranked(singles: list[tuple], minimum: int) -> list[tuple]:
    """The grid's rows of one minimum size, best first (ties in the grid's order)."""
    return sorted((row for row in singles if row[1]["min_points"] == minimum), key=lambda row: row[0], reverse=True)


def _contenders(singles: list[tuple], grid: GroupingTuningConfig) -> list[tuple[float, float]]:
    """The (link, shift) pairs among the ``scale_candidates`` + 1 best scored so far at some
    minimum size: whichever setting wins the grid, the scale search takes its candidates
    from these, so the cache keeps their proposals and answers (about 10 MB per pair for 30
    scenes) and drops the others'. With the default grid (16 pairs, three sizes, the best
    nine of each) that can be most of the grid."""
    keep = set()
    for minimum in grid.min_points:
        keep |= {_scale_pair(row[1]) for row in _ranked(singles, minimum)[: grid.scale_candidates + 1]}
    return list(keep)


def _add_scales(best: tuple, singles: list[tuple], grid: GroupingTuningConfig, score) -> tuple:
    """Greedy forward selection of ``GroupingConfig.more_scales``: candidates are the best
    ``grid.scale_candidates`` other (link, shift) pairs at the chosen minimum size; each round
    adds the one whose union scores best, while it gains ``grid.min_scale_gain`` mean mAP."""

    others = [row for row in _ranked(singles, best[1]["min_points"]) if _scale_pair(row[1]) != _scale_pair(best[1])]
    candidates = [_scale_pair(row[1]) for row in others[: grid.scale_candidates]]
    while len(best[1].get("more_scales", ())) + 1 < grid.max_scales:
        chosen = best[1].get("more_scales", ())
        tried = [score({**best[1], "more_scales": (*chosen, extra)}) for extra in candidates if extra not in chosen]
        if not tried:
            break
        better = max(tried, key=lambda row: row[0])
        if better[0][0] < best[0][0] + grid.min_scale_gain:
            break
        best = better
    return best


def train_point_segmentation(
    dataset: Path,
    out: Path,
    train: TrainConfig | None = None,
    config: PointSegConfig | None = None,
    progress: bool = True,
    tuning: GroupingTuningConfig | None = None,
    tune_also: list[Path] | tuple[Path, ...] = (),
    refine_also: list[Path] | tuple[Path, ...] = (),
) -> dict:
    """Train the refiner, then the backbone on ``dataset/train`` (mAP on ``dataset/val``
    after every epoch), tune the grouping on the validation scenes, and write the model to
    ``out``; checkpoints and resume as the training engine does them (docs/training.md).
    The grouping is tuned on the mean over ``dataset/val`` and the val split of every
    ``tune_also`` dataset. The refiner also learns from the ground-truth instances of every
    ``refine_also`` dataset's train split: it classifies whole objects, so more instance
    shapes widen what it recognises at a few seconds per scene, while the backbone's epochs
    would cost minutes per extra scene."""
    train, config, tuning = train or TrainConfig(), config or PointSegConfig(), tuning or GroupingTuningConfig()
    run = Run.open(dataset, out, train, progress, tune_also)
    run.settings["config"] = config.to_json()
    run.settings["train"].pop("compile")  # rounding, not what is computed: either way resumes
    run.same_run = _same_run
    refine_settings = asdict(config.refine)
    refine_dirs, extra = run.more_scenes("--refine-also", refine_also, refine_settings, "refine_also")
    run.say(f"fusing {sum(len(d) for d in run.tune_dirs)} validation scenes ...")
    tune_sets = [[_Prepared(s, config) for s in load_samples(dirs)] for dirs in run.tune_dirs]

    def load_training() -> list[_Prepared]:
        run.say(f"fusing {len(run.train_dirs)} training scenes ...")
        return [_Prepared(s, config) for s in load_samples(run.train_dirs)]

    more_scenes = [d for dirs in refine_dirs for d in dirs]
    hooks = _PointHooks(train, config, tuning, load_training, len(run.train_dirs), tune_sets, more_scenes)
    result = fit(
        run,
        [
            Once("refiner", hooks.train_refiner, hooks.restore_refiner, settings=refine_settings),
            Epochs(
                "backbone",
                hooks,
                train.epochs,
                train.scenes_per_step,
                train.learning_rate,
                train.weight_decay,
                validate_every=train.validate_every,
                compile=train.compile,
            ),
            Once("grouping tuning", hooks.tune),
        ],
    )
    trained, tuned = result.trained["backbone"], result.results["grouping tuning"]
    best, grid = tuned["best"], tuned["tuning"]
    config = replace(config, grouping=replace(config.grouping, **best))
    chosen = grid[grouping_name(best)]
    # The last epoch's validation used the untuned grouping on dataset/val alone; the tuned
    # figures are means over the tuning sets.
    untuned = {f"untuned_{k}": v for k, v in trained.metrics.items()}
    final = {"mAP": chosen["mAP"], "AP50": chosen["AP50"], "mAP_per_set": chosen["mAP_per_set"], **untuned}
    training = result.record("backbone", final_val=final, grouping_tuning=grid, grouping=best, refine_also=extra)
    save_model(out, trained.network, config, training, hooks.refiner)
    return training


class _PointHooks:
    """The point network's hooks for the training engine. The refiner learns from ground-truth
    instances only, so it trains before (and independently of) the backbone, and every epoch
    is validated with it."""

    def __init__(
        self,
        train: TrainConfig,
        config: PointSegConfig,
        tuning: GroupingTuningConfig,
        load_training: Callable[[], list[_Prepared]],
        training_scenes: int,
        tune_sets: list[list[_Prepared]],
        refine_dirs: list[Path] | None = None,
    ):
        self.train, self.config, self.tuning = train, config, tuning
        self._load_training, self._items, self.training_scenes = load_training, None, training_scenes
        self.tune_sets, self.val_items = tune_sets, tune_sets[0]
        self.refiner: ProposalNet | None = None
        self.refine_dirs = refine_dirs or []
        """Scenes whose ground-truth instances the refiner learns from besides the training scenes."""

    @property
    def items(self) -> list[_Prepared]:
        """The training scenes, fused when a stage first needs them: a resumed run whose
        refiner and backbone are done only re-tunes, and skips fusing them."""
        if self._items is None:
            self._items = self._load_training()
        return self._items

    def train_refiner(self, result: Fit) -> dict:
        refine = self.config.refine
        samples = [item.sample for item in self.items]
        if self.refine_dirs:
            result.run.say(f"fusing {len(self.refine_dirs)} more scenes for the refiner ...")
            samples += load_samples(self.refine_dirs)
        examples = ProposalExamples(samples, self.config.grouping.min_points, refine.scale_range)
        result.run.say(f"training the proposal refiner on {len(examples)} instances ...")
        self.refiner = train_refiner(examples, len(CATEGORY_NAMES), refine, self.train.device, result.run.say)
        return {"network": self.refiner.state_dict()}

    def restore_refiner(self, state: dict) -> None:
        self.refiner = ProposalNet(len(CATEGORY_NAMES), self.config.refine.width, self.config.refine.local_geometry).to(
            self.train.device
        )
        self.refiner.load_state_dict(state["network"])
        self.refiner.eval()

    def examples(self) -> int:
        return self.training_scenes

    def build(self) -> PointSegNet:
        return PointSegNet(self.config.network, len(CATEGORY_NAMES))

    def loss(self, network: PointSegNet, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        device = self.train.device
        items = [self.items[i] for i in batch.indices]
        features, hierarchy, semantic, offsets = _batch(items, batch.rng, self.train.stretch_range)
        outputs = network(torch.from_numpy(features).to(device), hierarchy_tensors(hierarchy, device))
        loss = point_losses(
            outputs,
            torch.from_numpy(semantic).to(device),
            torch.from_numpy(offsets).to(device),
            self.train.offset_weight,
        )
        return loss["total"], {k: float(v.detach()) for k, v in loss.items()}

    def validate(self, network: PointSegNet) -> dict[str, float]:
        return validation_ap(network, self.refiner, self.config, self.val_items, self.train.device)

    def tune(self, result: Fit) -> dict:
        run, trained = result.run, result.trained["backbone"]
        run.say(
            "tuning the grouping (link, shift, minimum size, then more scales, the semantic weight and the "
            "refiner views) "
            "on the validation scenes ..."
        )
        best, tuning = tune_grouping(
            trained.network, self.refiner, self.config, self.tuning, self.tune_sets, self.train.device, run.say
        )
        return {"best": best, "tuning": tuning}

    def summary(self, record: dict) -> str:
        losses = f"loss {record['total']:.3f} (semantic {record['semantic']:.3f}, offset {record['offset']:.3f})"
        if "mAP" not in record:  # an epoch that does not validate (TrainConfig.validate_every)
            return losses
        scores = " ".join(f"{name} {100 * record[name]:.1f}" for name in ("mAP", "AP25", "AP50"))
        return f"{losses} | val {scores}"


def _same_run(saved: dict, current: dict) -> bool:
    """Whether a checkpoint continues this run: same training settings, backbone and scenes
    (grouping and refinement settings do not change what the backbone learns)."""
    return (
        saved.get("train") == current["train"]
        and saved.get("config", {}).get("network") == current["config"]["network"]
        and saved.get("scenes") == current["scenes"]
    )
