"""Naming each 2D mask by a second look at its crop (the RGB branch's mask classifier).

The detector names an instance by the category channel of its centre heatmap, one stride-8
cell that sees a whole view. On instances it never met, that name is the branch's largest
error: box against tall box, cup against mug, pear against fruit (category-blind mAP about 25
points above the named one on the unseen-instance validation scenes). Two-stage detectors
(Mask R-CNN's box head) classify each detection again from features cropped to it; here a
small CNN looks at each mask's own square crop of the view (RGB, depth about the mask's
median, normals and the mask itself, at ``NamingConfig.crop`` pixels) together with the
mask's metric size (its extent in metres at its depth: the crop's resampling hides it), and
gives a probability per category. It is trained on the ground-truth masks of the training
views, apart from the detector, so it can be trained again without touching the detector.
The merging then lets every mask vote with its score times these probabilities
(``merge.mask_votes``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.rgb.config import ImageNetConfig, NamingConfig
from clutter_shape.segmentation.rgb.data import ViewImage, network_input
from clutter_shape.segmentation.rgb.detect import ViewMasks
from clutter_shape.segmentation.rgb.network import conv_bn
from clutter_shape.training.engine import one_cycle
from clutter_shape.training.prefetch import prefetched

DEPTH_CHANNEL = 3
"""Where ``data.network_input`` puts depth: replaced in a crop by depth about the mask's median."""
RELATIVE_DEPTH_SPREAD = 0.05
"""Depth in a crop enters as (depth - the mask's median depth) / 5 cm."""
SIZE_FEATURES = 5
"""Per mask: log of its median depth, its box's width and height and the crop's side in
metres, and of the square root of its area in square metres."""


class MaskClassifier(nn.Module):
    """(n, channels, crop, crop) crops and (n, SIZE_FEATURES) sizes -> (n, C) category logits."""

    def __init__(self, in_channels: int, num_categories: int, config: NamingConfig):
        super().__init__()
        layers, c_in = [], in_channels
        for level, width in enumerate(config.widths):
            layers.append(conv_bn(c_in, width, stride=2))
            if 0 < level < len(config.widths) - 1:  # one more layer at the middle resolutions
                layers.append(conv_bn(width, width))
            c_in = width
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Linear(2 * c_in + SIZE_FEATURES, config.hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(config.dropout),
            nn.Linear(config.hidden, num_categories),
        )
        self.memory_format = torch.channels_last
        self.to(memory_format=self.memory_format)

    def forward(self, crops: torch.Tensor, sizes: torch.Tensor) -> torch.Tensor:
        x = self.features(crops.contiguous(memory_format=self.memory_format))
        pooled = torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)
        return self.head(torch.cat([pooled, sizes], dim=1))


def mask_crops(
    inputs: torch.Tensor, depth: torch.Tensor, focal: torch.Tensor, view: torch.Tensor, masks: torch.Tensor, size: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Square crops around masks and their metric sizes.

    ``inputs`` (B, C, h, w) is the network input of the views, ``depth`` (B, h, w) their depth
    (m, 0 = none), ``focal`` (B,) their focal lengths (px), ``view`` (n,) the view of each mask
    and ``masks`` (n, h, w) bool the masks (none empty). Each crop is the square of side 1.25
    times the mask box's longer side about the box centre (so the aspect ratio survives),
    resampled to ``size`` x ``size``: the input channels (bilinear; depth nearest, about the
    mask's median depth), then the mask. Returns (n, C + 1, size, size) and (n, SIZE_FEATURES)."""
    n, (h, w) = len(masks), masks.shape[-2:]
    if n == 0:
        return inputs.new_zeros((0, inputs.shape[1] + 1, size, size)), inputs.new_zeros((0, SIZE_FEATURES))
    rows, cols = masks.any(dim=2), masks.any(dim=1)
    y0, x0 = rows.float().argmax(dim=1), cols.float().argmax(dim=1)
    y1, x1 = h - rows.flip(1).float().argmax(dim=1), w - cols.flip(1).float().argmax(dim=1)
    box_h, box_w = (y1 - y0).float(), (x1 - x0).float()
    half = 0.625 * torch.maximum(box_h, box_w)
    cy, cx = 0.5 * (y0 + y1).float(), 0.5 * (x0 + x1).float()
    theta = torch.zeros((n, 2, 3), dtype=inputs.dtype, device=inputs.device)
    theta[:, 0, 0], theta[:, 0, 2] = 2 * half / w, 2 * cx / w - 1
    theta[:, 1, 1], theta[:, 1, 2] = 2 * half / h, 2 * cy / h - 1
    grid = F.affine_grid(theta, [n, 1, size, size], align_corners=False)
    image = torch.empty((n, inputs.shape[1], size, size), dtype=inputs.dtype, device=inputs.device)
    raw = torch.empty((n, 1, size, size), dtype=inputs.dtype, device=inputs.device)
    for b in torch.unique(view).tolist():  # one view's input at a time: no (n, C, h, w) copy
        picked = torch.nonzero(view == b).flatten()
        stacked = grid[picked].reshape(1, -1, size, 2)  # the view's crops one under another
        image[picked] = _stacked_sample(inputs[b : b + 1], stacked, "bilinear", len(picked), size)
        raw[picked] = _stacked_sample(depth[b : b + 1, None], stacked, "nearest", len(picked), size)
    mask_crop = F.grid_sample(masks[:, None].to(inputs.dtype), grid, mode="bilinear", align_corners=False)
    median = torch.stack([valid_median(depth[v][mask]) for v, mask in zip(view.tolist(), masks, strict=True)])
    relative = torch.where(raw > 0, (raw - median[:, None, None, None]) / RELATIVE_DEPTH_SPREAD, 0.0)
    image[:, DEPTH_CHANNEL : DEPTH_CHANNEL + 1] = relative.clamp(-3.0, 3.0)
    metres = median / focal[view]  # metres per pixel at the mask's depth
    area = masks.flatten(1).view(torch.uint8).sum(dim=1, dtype=torch.int32).float()  # a bool sum is 3x slower
    sizes = torch.stack(
        [median, box_w * metres, box_h * metres, 2 * half * metres, area.sqrt() * metres], dim=1
    ).clamp_min(1e-4)
    return torch.cat([image, mask_crop], dim=1), sizes.log()


def valid_median(depth: torch.Tensor) -> torch.Tensor:
    """The median of a mask's measured depths (the lower one of an even count, as
    ``torch.median``), 0.65 m where the sensor measured none of them."""
    measured = depth[depth > 0]
    return measured.median() if len(measured) else depth.new_tensor(0.65)


def _stacked_sample(source: torch.Tensor, grid: torch.Tensor, mode: str, count: int, size: int) -> torch.Tensor:
    """(count, C, size, size) samples of ``source`` (1, C, h, w) at ``grid`` (1, count * size, size, 2)."""
    sampled = F.grid_sample(source, grid, mode=mode, align_corners=False)  # (1, C, count * size, size)
    return sampled[0].unflatten(1, (count, size)).transpose(0, 1)


def view_mask_stack(labels: list[np.ndarray], ids: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """The masks ``labels[k] == ids[k][j]`` of every view k, stacked: (n,) view index and
    (n, h, w) bool masks, view by view in ``ids`` order."""
    view = np.concatenate([np.full(len(i), k, dtype=np.int64) for k, i in enumerate(ids)])
    masks = np.concatenate([lab[None] == np.asarray(i)[:, None, None] for lab, i in zip(labels, ids, strict=True)])
    return torch.from_numpy(view), torch.from_numpy(masks)


def classifier_inputs(
    inputs: torch.Tensor, views: list[ViewImage], labels: list[np.ndarray], ids: list[np.ndarray], crop: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops and sizes of the masks ``labels[k] == ids[k][j]`` (at the network's resolution) of
    ``views``, whose network input (``data.network_input``) is ``inputs``."""
    depth = torch.from_numpy(np.stack([v.depth for v in views]).astype(np.float32))
    focal = torch.tensor([v.focal for v in views], dtype=torch.float32)
    view, masks = view_mask_stack(labels, ids)
    return mask_crops(inputs, depth, focal, view, masks, crop)


def instance_ids(labels: np.ndarray, min_pixels: int) -> np.ndarray:
    """Scene instances of a label image with at least ``min_pixels`` pixels."""
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    return ids[counts >= min_pixels].astype(np.int64)


def train_mask_classifier(
    views: list[list[ViewImage]],
    val_views: list[ViewImage],
    net_config: ImageNetConfig,
    config: NamingConfig,
    prepare: Callable[[ViewImage, np.random.Generator], ViewImage],
    device: str,
    say: Callable[[str], None],
) -> tuple[MaskClassifier, list[dict]]:
    """The mask classifier trained on the ground-truth masks of the training views, and its
    history (loss, training accuracy and validation accuracy per epoch).

    ``views`` holds each training view's renderings (one sensor and another of the same
    scene; a step draws one at random, as the 2D network trains); ``prepare`` augments a view
    (flip, colours), the same augmentation the 2D network meets. AdamW with the engine's
    one-cycle schedule; the share of the masks of ``val_views`` named right is printed after
    each epoch."""
    torch.manual_seed(config.seed)
    ids = [instance_ids(renderings[0].labels, config.min_pixels) for renderings in views]
    usable = np.array([i for i, found in enumerate(ids) if len(found)], dtype=np.int64)
    network = MaskClassifier(net_config.input_channels + 1, len(CATEGORY_NAMES), config).to(device)
    per_epoch = int(np.ceil(len(usable) / config.views_per_step))
    optimizer, scheduler = one_cycle(network, config.learning_rate, config.weight_decay, config.epochs * per_epoch)
    val_inputs = _labelled_inputs(val_views, net_config, config)
    history = []
    for epoch in range(config.epochs):
        rng = np.random.default_rng([config.seed, epoch])
        order = rng.permutation(usable)

        def draw(start: int, rng: np.random.Generator = rng, order: np.ndarray = order) -> tuple:
            chosen = order[start : start + config.views_per_step]
            drawn = [prepare(views[i][rng.integers(len(views[i]))], rng) for i in chosen]
            return _labelled_inputs(drawn, net_config, config, [ids[i] for i in chosen])

        network.train()
        losses, correct, total = [], 0, 0
        for crops, sizes, target in prefetched(draw, range(0, len(order), config.views_per_step)):
            logits = network(crops.to(device), sizes.to(device))
            target = target.to(device)
            loss = F.cross_entropy(logits, target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            losses.append(float(loss.detach()))
            correct += int((logits.argmax(1) == target).sum())
            total += len(target)
        network.eval()
        with torch.no_grad():
            crops, sizes, target = val_inputs
            named = torch.cat([network(c.to(device), s.to(device)).argmax(1).cpu() for c, s in _chunks(crops, sizes)])
        record = {
            "epoch": epoch + 1,
            "loss": float(np.mean(losses)),
            "accuracy": correct / max(total, 1),
            "val_accuracy": float((named == target).float().mean()),
        }
        history.append(record)
        say(
            f"mask classifier epoch {epoch + 1}/{config.epochs}: loss {record['loss']:.3f}, training accuracy "
            f"{100 * record['accuracy']:.1f}%, validation masks named right {100 * record['val_accuracy']:.1f}%"
        )
    return network.eval(), history


def _labelled_inputs(
    views: list[ViewImage], net_config: ImageNetConfig, config: NamingConfig, ids: list[np.ndarray] | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Crops, sizes and categories of the ground-truth masks of labelled ``views``."""
    ids = ids if ids is not None else [instance_ids(view.labels, config.min_pixels) for view in views]
    labels = [view.labels for view in views]
    crops, sizes = classifier_inputs(network_input(views, net_config), views, labels, ids, config.crop)
    target = [view.categories[int(i)] for view, found in zip(views, ids, strict=True) for i in found]
    return crops, sizes, torch.tensor(target, dtype=torch.long)


def _chunks(crops: torch.Tensor, sizes: torch.Tensor, step: int = 512):
    for start in range(0, len(crops), step):
        yield crops[start : start + step], sizes[start : start + step]


@torch.no_grad()
def name_masks(
    classifier: MaskClassifier, inputs: torch.Tensor, views: list[ViewImage], found: list[ViewMasks], crop: int
) -> list[ViewMasks]:
    """``found`` (each view's masks at full resolution) named again: each mask's
    ``category_scores`` are the mean of the classifier's probabilities and the detector's
    centre heat normalised over the categories, and its category the likeliest. The two err
    differently (one looks at the mask's crop, the other at the whole view): on the
    validation scenes the mean beat either alone (docs/rgb-segmentation.md). ``inputs`` is the
    views' network input, on the classifier's device. A mask left without pixels at the
    network's resolution keeps the detector's heat alone."""
    device = inputs.device
    labels, ids = [], []
    for view, masks in zip(views, found, strict=True):
        h, w = view.depth.shape
        full_h, full_w = masks.labels.shape
        rows, cols = np.arange(h) * full_h // h + full_h // (2 * h), np.arange(w) * full_w // w + full_w // (2 * w)
        small = masks.labels[np.ix_(rows, cols)]
        labels.append(small)
        ids.append(np.intersect1d(np.unique(small[small >= 0]), np.arange(len(masks.score))))
    crops, sizes = classifier_inputs(inputs.cpu(), views, labels, ids, crop)
    probability = torch.softmax(classifier(crops.to(device), sizes.to(device)), dim=1).cpu().numpy()
    named, start = [], 0
    for masks, present in zip(found, ids, strict=True):
        heat = masks.heat if masks.heat is not None else np.eye(probability.shape[1])[masks.category]
        scores = heat / np.maximum(heat.sum(axis=1, keepdims=True), 1e-12)
        scores[present] = 0.5 * (scores[present] + probability[start : start + len(present)])
        start += len(present)
        named.append(replace(masks, category=scores.argmax(1).astype(np.int64), category_scores=scores))
    return named
