"""Training the shape regressor: chamfer distance between the sampled deformed template
and the true shape, summed over the three heads; validation CD per head after every epoch
(one ``training.Epochs`` stage of the training engine: checkpoints and resume)."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.chamfer import chamfer_distance, chamfer_torch
from clutter_shape.geometry.transforms import rotation_z
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id, get_category
from clutter_shape.objects.deformation import Deformation, deform_points
from clutter_shape.shape.config import RegressorConfig, ShapeTrainConfig
from clutter_shape.shape.model_io import save_shape_model
from clutter_shape.shape.regressor import LEARNT_MODES, ShapeRegressor, TemplateBank, deformed_samples
from clutter_shape.shape.samples import ShapeSample, fixed_count, load_shape_samples
from clutter_shape.shape.templates import Template, distinct_turns, load_templates
from clutter_shape.training import Batch, Epochs, Run, fit

CM = 100.0
"""The training loss is computed in centimetres (values of order one)."""


def augment(
    sample: ShapeSample, config: ShapeTrainConfig, points: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(observed (points, 3), truth) of a sample with a random F_sur and stretch (both), pose
    noise and jitter (observed only); symmetric categories turn both by a random angle about z."""
    symmetric = get_category(sample.category).symmetric
    low, high = np.log(config.augment_scale[0]), np.log(config.augment_scale[1])
    stretch = np.exp(rng.uniform(low, high, 3)).astype(np.float32)
    if symmetric:
        stretch[1] = stretch[0]
    observed = fixed_count(sample.observed, points, rng)
    truth = sample.truth
    if config.augment_surface > 0:
        extra = Deformation(surface=float(rng.uniform(-config.augment_surface, config.augment_surface)))
        z_bounds = (float(truth[:, 2].min()), float(truth[:, 2].max()))
        truth = deform_points(truth, extra, z_bounds)
        offset = 0.5 * (truth.min(axis=0) + truth.max(axis=0))  # the canonical origin stays the box centre
        truth = truth - offset
        observed = deform_points(observed, extra, z_bounds) - offset
    observed, truth = observed * stretch, truth * stretch
    if symmetric:
        turn = rotation_z(rng.uniform(0, 2 * np.pi)).astype(np.float32)
        observed, truth = observed @ turn.T, truth @ turn.T
    noise = rotation_z(rng.normal(0, config.augment_yaw)).astype(np.float32)
    observed = observed @ noise.T + rng.normal(0, config.augment_shift, 3)
    observed = observed + rng.normal(0, config.augment_jitter, observed.shape)
    return observed.astype(np.float32), truth.astype(np.float32)


def nearest_templates(
    samples: list[ShapeSample], templates: dict[str, Template], points: int = 1024
) -> list[tuple[str, np.ndarray]]:
    """Per sample, the key of its category's template that its true shape is nearest to and
    the template's half turn (diagonal (3,), ``templates.distinct_turns``) that brings it
    nearest (each template stretched per axis to the truth's box; chamfer both ways): what
    training pairs it with, what the estimator's fit should pick. One template that no
    forgiven turn changes: that key and the identity."""
    options: dict[str, list[tuple[str, np.ndarray]]] = {}
    clouds = {}
    for key, template in templates.items():
        for turn in distinct_turns(template):
            options.setdefault(template.category, []).append((key, turn))
    for choices in options.values():
        if len(choices) > 1:
            for key in dict.fromkeys(k for k, _ in choices):
                surface = trimesh.sample.sample_surface(templates[key].mesh, points, seed=0)[0]
                clouds[key] = (surface - 0.5 * (surface.min(axis=0) + surface.max(axis=0))) / np.ptp(surface, axis=0)
    chosen = []
    for sample in samples:
        choices = options.get(sample.category, [(sample.category, np.ones(3))])
        if len(choices) == 1:
            chosen.append(choices[0])
            continue
        truth = sample.truth - 0.5 * (sample.truth.min(axis=0) + sample.truth.max(axis=0))
        extent = np.ptp(sample.truth, axis=0)
        tree = cKDTree(truth)
        costs = [chamfer_distance(clouds[key] * turn * extent, truth, tree_b=tree) for key, turn in choices]
        chosen.append(choices[int(np.argmin(costs))])
    return chosen


def turned_sample(sample: ShapeSample, turn: np.ndarray) -> ShapeSample:
    """``sample`` seen in its frame turned by the half turn ``turn`` (diagonal (3,)), which its
    group forgives: the frame in which its paired template lies as it does."""
    if np.all(turn == 1):
        return sample
    pose = None if sample.T_world_obj is None else sample.T_world_obj @ np.diag([*turn, 1.0])
    flip = turn.astype(np.float32)
    return dataclasses.replace(sample, observed=sample.observed * flip, truth=sample.truth * flip, T_world_obj=pose)


def batch_loss(
    network: ShapeRegressor,
    bank: TemplateBank,
    keys: list[str],
    observed: torch.Tensor,
    truth: torch.Tensor,
    generator: torch.Generator | None,
) -> dict[str, torch.Tensor]:
    """Per head, (B,) chamfer distance in cm^2 between the deformed template (``keys``: each
    item's template) and the truth."""
    device = observed.device
    template = torch.stack([bank.network_points[k] for k in keys]).to(device)
    ids = torch.tensor([category_id(bank.category_of(k)) for k in keys], device=device)
    outputs = network(observed, template, ids)
    losses = {}
    for mode, (scale, surface) in outputs.items():
        loss = observed.new_zeros(len(keys))
        for name in dict.fromkeys(keys):
            rows = torch.tensor([i for i, k in enumerate(keys) if k == name], device=device)
            predicted = deformed_samples(bank, name, scale[rows], surface[rows], generator)
            loss = loss.index_put((rows,), chamfer_torch(predicted * CM, truth[rows] * CM))
        losses[mode] = loss
    return losses


def validation_cd(
    network: ShapeRegressor,
    bank: TemplateBank,
    samples: list[ShapeSample],
    keys: list[str],
    points: int,
    device: str,
) -> dict[str, float]:
    """Mean chamfer distance (mm^2) per head, and of the undeformed template ("none"), each
    sample on its template ``keys``."""
    totals = {mode: 0.0 for mode in (*LEARNT_MODES, "none")}
    with torch.no_grad():
        for start in range(0, len(samples), 64):
            chunk = samples[start : start + 64]
            observed = np.stack(
                [fixed_count(s.observed, points, np.random.default_rng(i)) for i, s in enumerate(chunk)]
            )
            truth = np.stack([s.truth for s in chunk])
            chunk_keys = keys[start : start + 64]
            losses = batch_loss(
                network,
                bank,
                chunk_keys,
                torch.from_numpy(observed).to(device),
                torch.from_numpy(truth).to(device),
                None,
            )
            for mode, loss in losses.items():
                totals[mode] += float(loss.sum()) * 100  # cm^2 -> mm^2
            for i, name in enumerate(chunk_keys):
                ones = torch.ones(1, 3, device=device)
                plain = deformed_samples(bank, name, ones, torch.zeros(1, device=device))
                totals["none"] += (
                    float(chamfer_torch(plain * CM, torch.from_numpy(truth[i : i + 1]).to(device) * CM)) * 100
                )
    return {mode: total / max(len(samples), 1) for mode, total in totals.items()}


def train_shape(
    dataset: Path,
    out: Path,
    train: ShapeTrainConfig | None = None,
    config: RegressorConfig | None = None,
    templates: dict[str, Template] | None = None,
    progress: bool = True,
) -> dict:
    """Train on the instances of ``dataset/train`` (chamfer distance per head on
    ``dataset/val`` after every epoch), write the model with its templates to ``out``;
    checkpoints and resume as the training engine does them (docs/training.md)."""
    train, config = train or ShapeTrainConfig(), config or RegressorConfig()
    run = Run.open(dataset, out, train, progress)
    templates = templates if templates is not None else load_templates()
    run.say(f"collecting instances of {len(run.train_dirs)} training and {len(run.val_dirs)} validation scenes ...")
    train_samples = load_shape_samples(run.train_dirs, train.min_points, progress)
    val_samples = load_shape_samples(run.val_dirs, train.min_points, progress)
    missing = sorted({s.category for s in train_samples + val_samples} - {t.category for t in templates.values()})
    if missing:
        raise ClutterShapeError(
            f"no template for categories {', '.join(missing)}: build them with clutter-shape templates"
        )
    if not train_samples or not val_samples:
        raise ClutterShapeError(f"{dataset}: no instance has {train.min_points} observed points in train or val")
    digest = hashlib.sha256()
    for name in sorted(templates):
        digest.update(name.encode() + templates[name].vertices.tobytes() + templates[name].faces.tobytes())
    run.settings.update(
        config=config.to_json(), val_scenes=[d.name for d in run.val_dirs], templates=digest.hexdigest()
    )
    hooks = _ShapeHooks(train, config, templates, train_samples, val_samples)
    stage = Epochs("regressor", hooks, train.epochs, train.batch_size, train.learning_rate, train.weight_decay)
    result = fit(run, [stage])
    trained = result.trained["regressor"]
    final = {key.removeprefix("val_"): value for key, value in trained.metrics.items()}
    per_template = {key: hooks.train_keys.count(key) for key in sorted(set(hooks.train_keys))}
    training = result.record(
        "regressor",
        final_val_cd_mm2=final,
        train_instances=len(train_samples),
        train_instances_per_template=per_template,
    )
    save_shape_model(out, trained.network, config, templates, training)
    return training


class _ShapeHooks:
    """The regressor's hooks for the training engine."""

    def __init__(
        self,
        train: ShapeTrainConfig,
        config: RegressorConfig,
        templates: dict[str, Template],
        train_samples: list[ShapeSample],
        val_samples: list[ShapeSample],
    ):
        self.train, self.config, self.templates = train, config, templates
        train_pairs = nearest_templates(train_samples, templates)
        val_pairs = nearest_templates(val_samples, templates)
        self.train_keys = [key for key, _ in train_pairs]
        self.val_keys = [key for key, _ in val_pairs]
        self.train_samples = [turned_sample(s, turn) for s, (_, turn) in zip(train_samples, train_pairs, strict=True)]
        self.val_samples = [turned_sample(s, turn) for s, (_, turn) in zip(val_samples, val_pairs, strict=True)]

    def examples(self) -> int:
        return len(self.train_samples)

    def build(self) -> ShapeRegressor:
        self.bank = TemplateBank(self.templates, self.config.template_points, self.train.loss_points, self.train.seed)
        return ShapeRegressor(self.config, len(CATEGORY_NAMES))

    def loss(self, network: ShapeRegressor, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        device = self.train.device
        chosen = [self.train_samples[i] for i in batch.indices]
        pairs = [augment(s, self.train, self.config.input_points, batch.rng) for s in chosen]
        observed = torch.from_numpy(np.stack([p[0] for p in pairs])).to(device)
        truth = torch.from_numpy(np.stack([p[1][: self.train.loss_points * 2] for p in pairs])).to(device)
        keys = [self.train_keys[i] for i in batch.indices]
        per_head = batch_loss(network, self.bank, keys, observed, truth, batch.generator)
        loss = sum(value.mean() for value in per_head.values())
        return loss, {f"train_{mode}": float(value.mean().detach()) * 100 for mode, value in per_head.items()}

    def validate(self, network: ShapeRegressor) -> dict[str, float]:
        metrics = validation_cd(
            network, self.bank, self.val_samples, self.val_keys, self.config.input_points, self.train.device
        )
        return {f"val_{mode}": value for mode, value in metrics.items()}

    def summary(self, record: dict) -> str:
        return (
            f"train CD {record['train_full']:.1f} mm^2 | val CD full {record['val_full']:.1f}, "
            f"scale {record['val_scale']:.1f}, surface {record['val_surface']:.1f}, none {record['val_none']:.1f}"
        )
