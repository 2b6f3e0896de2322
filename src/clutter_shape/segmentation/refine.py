"""Top-down refinement of proposals (SoftGroup's second stage, simplified).

Per-point category scores in a dense pile are noisy, while a whole object is easy to
recognise. A small PointNet looks at each proposal's points in the proposal's own frame
(centred, metric size kept) and predicts its category and its IoU with the object it
covers; a proposal's score is p(category) x predicted IoU, so full objects outrank
fragments and merges of two objects when proposals overlap. p(category) may blend in the
backbone's per-point scores (``GroupingConfig.semantic_weight``, see ``predict``).
"""

from __future__ import annotations

import zlib

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from clutter_shape.dataset.cloud import CloudSample
from clutter_shape.geometry.eigen3 import smallest_eigenvector, symmetric_eigenvalues
from clutter_shape.geometry.transforms import MIRROR_X, rotation_z
from clutter_shape.segmentation.augment import is_identity, stretch_factors
from clutter_shape.segmentation.config import RefineConfig
from clutter_shape.training.prefetch import prefetched

LOCAL_SCALE = 0.1
"""Proposal coordinates enter the network in units of 10 cm (sizes stay metric)."""


LOCAL_GEOMETRY_CHANNELS = 5
"""Per-point outward normal (3), curvature and linearity of the point's neighbourhood."""


class ProposalNet(nn.Module):
    """PointNet over a proposal: (b, p, 4) features -> category logits (b, c) and IoU (b,).

    With ``local_geometry`` = k > 0 every point also carries the shape of its k nearest
    neighbours (``local_geometry``), computed inside ``forward`` from the (augmented)
    coordinates, so training and scoring see the same thing."""

    def __init__(self, num_categories: int, width: int = 128, local_geometry: int = 0):
        super().__init__()
        self.local_geometry = local_geometry
        inputs = 4 + (LOCAL_GEOMETRY_CHANNELS if local_geometry else 0)
        self.points = nn.Sequential(
            nn.Conv1d(inputs, width // 2, 1), nn.BatchNorm1d(width // 2), nn.ReLU(inplace=True),
            nn.Conv1d(width // 2, width, 1), nn.BatchNorm1d(width), nn.ReLU(inplace=True),
            nn.Conv1d(width, 2 * width, 1), nn.BatchNorm1d(2 * width), nn.ReLU(inplace=True),
        )  # fmt: skip
        self.head = nn.Sequential(
            nn.Linear(4 * width, 2 * width), nn.BatchNorm1d(2 * width), nn.ReLU(inplace=True),
            nn.Linear(2 * width, width), nn.ReLU(inplace=True),
        )  # fmt: skip
        self.category = nn.Linear(width, num_categories)
        self.iou = nn.Linear(width, 1)

    def inputs(self, features: torch.Tensor) -> torch.Tensor:
        """(b, p, 4) proposal features -> the network's per-point inputs: with
        ``local_geometry``, each point's local shape appended (no gradients flow through it).
        ``forward`` takes either; training computes them ahead, in the thread that draws the
        next batch (about 40% of a refiner step's time, the neighbour search and the 3x3
        eigenproblems), so they overlap with the current batch's step."""
        if not self.local_geometry or features.shape[2] == 4 + LOCAL_GEOMETRY_CHANNELS:
            return features
        return torch.cat([features, local_geometry(features[:, :, :3], self.local_geometry)], dim=2)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.points(self.inputs(features).transpose(1, 2))
        pooled = torch.cat([x.max(dim=2).values, x.mean(dim=2)], dim=1)  # max: a cheaper backward than amax
        h = self.head(pooled)
        return self.category(h), torch.sigmoid(self.iou(h)).squeeze(1)


@torch.no_grad()
def local_geometry(xyz: torch.Tensor, neighbours: int, chunk: int = 256) -> torch.Tensor:
    """(b, p, 3) proposal coordinates -> (b, p, 5): for each point, the normal of the plane
    through its ``neighbours`` nearest points (turned away from the proposal's centre), the
    curvature 3 l0 / (l0 + l1 + l2) and the linearity (l2 - l1) / l2 of their covariance.

    A PointNet sees points one at a time, so flat faces and sharp edges (a box) and curved
    walls (a can, a bottle) differ for it only through the pooled coordinates; these
    features say it per point. On 256 points the exact neighbours by pairwise distance are
    cheaper than a tree per proposal; they are taken ``chunk`` proposals at a time, so a
    scene's thousand proposals need tens of MB, not a GB. The eigenproblems are solved in
    closed form (``geometry.eigen3``, several times faster than ``eigh``, the same to rounding)."""
    if len(xyz) > chunk:
        return torch.cat([local_geometry(part, neighbours, chunk) for part in xyz.split(chunk)])
    count = min(neighbours, xyz.shape[1])
    nearest = torch.cdist(xyz, xyz).topk(count, dim=2, largest=False).indices  # (b, p, k)
    batch = torch.arange(xyz.shape[0], device=xyz.device)[:, None, None]
    around = xyz[batch, nearest].double()  # (b, p, k, 3)
    around = around - around.mean(dim=2, keepdim=True)
    covariance = around.transpose(2, 3) @ around / count
    values = symmetric_eigenvalues(covariance)  # ascending
    normal = smallest_eigenvector(covariance, values[..., 0])
    outward = ((xyz - xyz.mean(dim=1, keepdim=True)).double() * normal).sum(dim=2, keepdim=True)
    normal = torch.where(outward < 0, -normal, normal)
    values = values.clamp_min(0)
    curvature = 3 * values[..., 0] / values.sum(dim=2).clamp_min(1e-12)
    linearity = (values[..., 2] - values[..., 1]) / values[..., 2].clamp_min(1e-12)
    return torch.cat([normal, curvature[..., None], linearity[..., None]], dim=2).to(xyz.dtype)


def proposal_features(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 4) float32: sampled points relative to the proposal centroid (/ 0.1 m) and their height."""
    chosen = rng.choice(len(points), count, replace=len(points) < count)
    picked = points[chosen].astype(np.float64)
    local = (picked - points.mean(axis=0)) / LOCAL_SCALE
    return np.concatenate([local, picked[:, 2:3] / 0.3], axis=1).astype(np.float32)


def _rotate_z(features: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Proposal features turned about z by a random angle, then mirrored in x half the time."""
    transform = rotation_z(rng.uniform(0, 2 * np.pi))
    if rng.integers(2):
        transform = MIRROR_X @ transform
    out = features.copy()
    out[:, :3] = features[:, :3] @ transform.T
    return out


def _stretch(features: np.ndarray, rng: np.random.Generator, scale_range: tuple[float, float]) -> np.ndarray:
    """Proposal features stretched per axis about the centroid (the height about the table)."""
    if is_identity(scale_range):
        return features
    factors = stretch_factors(rng, scale_range)
    out = features.copy()
    out[:, :3] *= factors.astype(np.float32)
    out[:, 3] *= np.float32(factors[2])
    return out


def _touch(tree: cKDTree, points: np.ndarray, gap: float = 0.006) -> bool:
    return bool(np.isfinite(tree.query(points, distance_upper_bound=gap)[0]).any())


class ProposalExamples:
    """Training proposals drawn from ground truth: whole instances, cut instances (IoU =
    kept fraction) and two touching instances merged (IoU = larger part / union), each
    stretched by a random factor per axis within ``scale_range``."""

    def __init__(self, samples: list[CloudSample], min_points: int = 30, scale_range: tuple[float, float] = (1.0, 1.0)):
        self.scale_range = scale_range
        self.instances: list[tuple[np.ndarray, int, list[int]]] = []  # points, category, touching
        for sample in samples:
            ids = [i for i in sample.instance_category if np.sum(sample.instance == i) >= min_points]
            clouds = {i: sample.points[sample.instance == i] for i in ids}
            trees = {i: cKDTree(clouds[i]) for i in ids}
            base = len(self.instances)
            index = {i: base + n for n, i in enumerate(ids)}
            for i in ids:
                touching = [index[j] for j in ids if j != i and _touch(trees[j], clouds[i])]
                self.instances.append((clouds[i], sample.instance_category[i], touching))

    def __len__(self) -> int:
        return len(self.instances)

    def draw(self, index: int, rng: np.random.Generator, count: int) -> tuple[np.ndarray, int, float]:
        points, category, touching = self.instances[index]
        kind = rng.random()
        iou = 1.0
        if kind < 0.3:  # cut by a random plane through the object
            normal = rng.normal(size=3)
            normal /= np.linalg.norm(normal)
            side = (points - points.mean(axis=0)) @ normal
            keep = side <= np.quantile(side, rng.uniform(0.3, 1.0))
            iou = float(keep.mean())
            points = points[keep]
        elif kind < 0.5 and touching:  # merged with a touching neighbour
            other, other_category, _ = self.instances[touching[rng.integers(len(touching))]]
            union = len(points) + len(other)
            if len(other) > len(points):
                category = other_category
            iou = max(len(points), len(other)) / union
            points = np.concatenate([points, other])
        features = _stretch(proposal_features(points, count, rng), rng, self.scale_range)
        return _rotate_z(features, rng), category, iou


def train_refiner(
    examples: ProposalExamples, num_categories: int, config: RefineConfig, device: str, progress=None
) -> ProposalNet:
    torch.manual_seed(config.seed)
    network = ProposalNet(num_categories, config.width, config.local_geometry).to(device)
    optimizer = torch.optim.AdamW(network.parameters(), lr=config.learning_rate, weight_decay=1e-4)
    steps = config.epochs * int(np.ceil(len(examples) / config.batch))
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=config.learning_rate, total_steps=steps)
    network.train()
    for epoch in range(config.epochs):
        rng = np.random.default_rng([config.seed, epoch])
        order = rng.permutation(len(examples))
        correct = total = 0

        def draw(start: int, rng: np.random.Generator = rng, order: np.ndarray = order) -> tuple:
            drawn = [examples.draw(int(i), rng, config.points) for i in order[start : start + config.batch]]
            features, target, iou = (np.stack(column) for column in zip(*drawn, strict=True))
            return network.inputs(torch.from_numpy(features).to(device)), target, iou

        # The next batch is drawn, with its inputs, while this one trains (one thread, in
        # order: the same draws).
        for features, target, iou in prefetched(draw, range(0, len(order), config.batch)):
            if len(target) < 2:
                continue
            target = torch.from_numpy(target).to(device)
            iou = torch.from_numpy(iou.astype(np.float32)).to(device)
            logits, predicted_iou = network(features)
            loss = nn.functional.cross_entropy(logits, target) + nn.functional.smooth_l1_loss(
                predicted_iou, iou, beta=0.1
            )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            correct += int((logits.argmax(1) == target).sum())
            total += len(target)
        if progress is not None:
            progress(f"refiner epoch {epoch + 1}/{config.epochs}: accuracy {100 * correct / max(total, 1):.1f}%")
    return network.eval()


def view_transform(view: int, views: int) -> np.ndarray:
    """The 3x3 turn of test view ``view`` of ``views``: about z by 2 pi view / views, and
    mirrored in x on odd views (the two augmentations training draws at random); view 0 is
    the identity."""
    transform = rotation_z(2 * np.pi * view / views)
    return MIRROR_X @ transform if view % 2 else transform


def proposal_rng(members: np.ndarray) -> np.random.Generator:
    """A proposal's own random stream for scoring, seeded by its point indices. Its sample,
    and so its score, does not depend on which other proposals are scored with it or in
    what order: the grouping tuning scores each grouping's proposals once and reuses the
    scores for every minimum size and every union of scales (``train._ProposalCache``)."""
    return np.random.default_rng(zlib.crc32(np.ascontiguousarray(members, dtype=np.int64).tobytes()))


@torch.no_grad()
def score_proposals(
    network: ProposalNet, points: np.ndarray, proposals: list[np.ndarray], count: int, device: str, views: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Category probabilities (m, c) and predicted IoU (m,) of each proposal (index arrays into points).

    With ``views`` > 1 each proposal is scored in that many views (another sample of its
    points, turned about z and mirrored as ``view_transform`` says) and the probabilities
    and IoU are averaged: the refiner learnt with random turns, so one view's answer on an
    unseen shape depends on how the object happens to lie. Each proposal's samples come
    from ``proposal_rng``, the first view's first: it is the one-view answer's input,
    unchanged."""
    num_categories = network.category.out_features
    if not proposals:
        return np.zeros((0, num_categories), np.float32), np.zeros(0, np.float32)
    streams = [proposal_rng(p) for p in proposals]
    stacked = []
    for view in range(views):
        features = np.stack(
            [proposal_features(points[p], count, rng) for p, rng in zip(proposals, streams, strict=True)]
        )
        if view:
            features[:, :, :3] = features[:, :, :3] @ view_transform(view, views).T.astype(np.float32)
        stacked.append(features)
    logits, iou = network(torch.from_numpy(np.concatenate(stacked)).to(device))
    probabilities = torch.softmax(logits, dim=1).reshape(views, len(proposals), num_categories).mean(dim=0)
    return probabilities.cpu().numpy(), iou.reshape(views, len(proposals)).mean(dim=0).cpu().numpy()
