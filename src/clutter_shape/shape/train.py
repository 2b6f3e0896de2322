"""Training the shape regressor: chamfer distance between the sampled deformed template
and the true shape, summed over the three heads; validation CD per head after every
epoch; checkpoints and resume."""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from clutter_shape.dataset.reader import train_val_scenes
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id, get_category
from clutter_shape.objects.deformation import Deformation, deform_points
from clutter_shape.shape.config import RegressorConfig, ShapeTrainConfig
from clutter_shape.shape.model_io import save_shape_model
from clutter_shape.shape.regressor import LEARNT_MODES, ShapeRegressor, TemplateBank, deformed_samples
from clutter_shape.shape.samples import ShapeSample, fixed_count, load_shape_samples
from clutter_shape.shape.templates import Template, load_templates
from clutter_shape.torch_io import (
    check_device,
    checkpoint_path,
    deterministic,
    one_cycle,
    resume,
    save_torch,
    training_state,
)

CM = 100.0
"""The training loss is computed in centimetres (values of order one)."""


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B,) spec chamfer distance: mean squared distance to the nearest point, both ways."""
    distance = torch.cdist(a, b).square()
    return distance.min(dim=2).values.mean(dim=1) + distance.min(dim=1).values.mean(dim=1)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)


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
        turn = _rotation_z(rng.uniform(0, 2 * np.pi))
        observed, truth = observed @ turn.T, truth @ turn.T
    noise = _rotation_z(rng.normal(0, config.augment_yaw))
    observed = observed @ noise.T + rng.normal(0, config.augment_shift, 3)
    observed = observed + rng.normal(0, config.augment_jitter, observed.shape)
    return observed.astype(np.float32), truth.astype(np.float32)


def batch_loss(
    network: ShapeRegressor,
    bank: TemplateBank,
    categories: list[str],
    observed: torch.Tensor,
    truth: torch.Tensor,
    generator: torch.Generator | None,
) -> dict[str, torch.Tensor]:
    """Per head, (B,) chamfer distance in cm^2 between the deformed template and the truth."""
    device = observed.device
    template = torch.stack([bank.network_points[c] for c in categories]).to(device)
    ids = torch.tensor([category_id(c) for c in categories], device=device)
    outputs = network(observed, template, ids)
    losses = {}
    for mode, (scale, surface) in outputs.items():
        loss = observed.new_zeros(len(categories))
        for name in dict.fromkeys(categories):
            rows = torch.tensor([i for i, c in enumerate(categories) if c == name], device=device)
            predicted = deformed_samples(bank, name, scale[rows], surface[rows], generator)
            loss = loss.index_put((rows,), chamfer(predicted * CM, truth[rows] * CM))
        losses[mode] = loss
    return losses


def validation_cd(
    network: ShapeRegressor, bank: TemplateBank, samples: list[ShapeSample], points: int, device: str
) -> dict[str, float]:
    """Mean chamfer distance (mm^2) per head, and of the undeformed template ("none")."""
    network.eval()
    totals = {mode: 0.0 for mode in (*LEARNT_MODES, "none")}
    with torch.no_grad():
        for start in range(0, len(samples), 64):
            chunk = samples[start : start + 64]
            observed = np.stack(
                [fixed_count(s.observed, points, np.random.default_rng(i)) for i, s in enumerate(chunk)]
            )
            truth = np.stack([s.truth for s in chunk])
            categories = [s.category for s in chunk]
            losses = batch_loss(
                network,
                bank,
                categories,
                torch.from_numpy(observed).to(device),
                torch.from_numpy(truth).to(device),
                None,
            )
            for mode, loss in losses.items():
                totals[mode] += float(loss.sum()) * 100  # cm^2 -> mm^2
            for i, name in enumerate(categories):
                ones = torch.ones(1, 3, device=device)
                plain = deformed_samples(bank, name, ones, torch.zeros(1, device=device))
                totals["none"] += float(chamfer(plain * CM, torch.from_numpy(truth[i : i + 1]).to(device) * CM)) * 100
    network.train()
    return {mode: total / max(len(samples), 1) for mode, total in totals.items()}


def train_shape(
    dataset: Path,
    out: Path,
    train: ShapeTrainConfig | None = None,
    config: RegressorConfig | None = None,
    templates: dict[str, Template] | None = None,
    progress: bool = True,
) -> dict:
    """Train on ``dataset/train``, validate on ``dataset/val``, write the model to ``out``.

    A checkpoint (``out`` + ``.checkpoint``) is written after every epoch; a rerun with the
    same settings resumes from it. The run is reproducible for a seed on one device.
    """
    with deterministic():
        return _train(dataset, out, train or ShapeTrainConfig(), config or RegressorConfig(), templates, progress)


def _train(
    dataset: Path,
    out: Path,
    train: ShapeTrainConfig,
    config: RegressorConfig,
    templates: dict[str, Template] | None,
    progress: bool,
) -> dict:
    device = train.device
    check_device(device)
    train_dirs, val_dirs = train_val_scenes(dataset, train.max_train_scenes, train.val_scenes)
    templates = templates if templates is not None else load_templates()
    started = time.perf_counter()
    say = (lambda text: tqdm.write(text)) if progress else (lambda text: None)
    say(f"collecting instances of {len(train_dirs)} training and {len(val_dirs)} validation scenes ...")
    train_samples = load_shape_samples(train_dirs, train.min_points, progress)
    val_samples = load_shape_samples(val_dirs, train.min_points, progress)
    missing = sorted({s.category for s in train_samples + val_samples} - set(templates))
    if missing:
        raise ClutterShapeError(
            f"no template for categories {', '.join(missing)}: build them with clutter-shape templates"
        )
    if not train_samples or not val_samples:
        raise ClutterShapeError(f"{dataset}: no instance has {train.min_points} observed points in train or val")

    torch.manual_seed(train.seed)
    bank = TemplateBank(templates, config.template_points, train.loss_points, train.seed)
    network = ShapeRegressor(config, len(CATEGORY_NAMES)).to(device)
    steps_per_epoch = int(np.ceil(len(train_samples) / train.batch_size))
    optimizer, scheduler = one_cycle(network, train.learning_rate, train.weight_decay, train.epochs * steps_per_epoch)
    digest = hashlib.sha256()
    for name in sorted(templates):
        digest.update(name.encode() + templates[name].vertices.tobytes() + templates[name].faces.tobytes())
    settings = {
        "train": asdict(train),
        "config": config.to_json(),
        "scenes": [d.name for d in train_dirs],
        "val_scenes": [d.name for d in val_dirs],
        "templates": digest.hexdigest(),
    }
    checkpoint = checkpoint_path(out)
    _, history, first_epoch = resume(checkpoint, settings, network, optimizer, scheduler)
    if first_epoch:
        say(f"resuming from {checkpoint} after epoch {first_epoch}")

    network.train()
    for epoch in range(first_epoch, train.epochs):
        rng = np.random.default_rng([train.seed, epoch])
        generator = torch.Generator().manual_seed(train.seed * 1000 + epoch)
        order = rng.permutation(len(train_samples))
        losses = []
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{train.epochs}", unit="step", disable=not progress)
        for step in bar:
            chosen = [train_samples[i] for i in order[step * train.batch_size : (step + 1) * train.batch_size]]
            pairs = [augment(s, train, config.input_points, rng) for s in chosen]
            observed = torch.from_numpy(np.stack([p[0] for p in pairs])).to(device)
            truth = torch.from_numpy(np.stack([p[1][: train.loss_points * 2] for p in pairs])).to(device)
            per_head = batch_loss(network, bank, [s.category for s in chosen], observed, truth, generator)
            loss = sum(value.mean() for value in per_head.values())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            losses.append({mode: float(value.mean().detach()) * 100 for mode, value in per_head.items()})
            bar.set_postfix(full=f"{losses[-1]['full']:.1f}mm2")
        metrics = validation_cd(network, bank, val_samples, config.input_points, device)
        record = {
            "epoch": epoch + 1,
            **{f"train_{m}": float(np.mean([step[m] for step in losses])) for m in LEARNT_MODES},
            **{f"val_{m}": v for m, v in metrics.items()},
        }
        history.append(record)
        say(
            f"epoch {epoch + 1}: train CD {record['train_full']:.1f} mm^2 | val CD full {metrics['full']:.1f}, "
            f"scale {metrics['scale']:.1f}, surface {metrics['surface']:.1f}, none {metrics['none']:.1f}"
        )
        save_torch(checkpoint, training_state(settings, network, optimizer, scheduler, history))
    final = validation_cd(network, bank, val_samples, config.input_points, device)
    training = {
        "final_val_cd_mm2": final,
        "dataset": str(dataset),
        "train_scenes": len(train_dirs),
        "train_instances": len(train_samples),
        "val_scenes": len(val_dirs),
        "settings": asdict(train),
        "history": history,
        "seconds": time.perf_counter() - started,
    }
    save_shape_model(out, network, config, templates, training)
    return training
