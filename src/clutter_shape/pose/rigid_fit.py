"""Similarity and rigid transforms fitted to point correspondences: Umeyama's closed form
(least squares, IEEE TPAMI 1991), batched, and a RANSAC around it for correspondences with
outliers (the pose network's canonical coordinates on points a segmentation gave a wrong
object, or on a corner it guessed badly)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def umeyama(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum_i w_i |target_i - (s R source_i + t)|^2, batched.

    source, target : (..., n, 3); weights : (..., n) >= 0 (default: all 1).
    Returns s (...,), R (..., 3, 3) proper rotations (det +1: a reflection is never
    returned, Umeyama's sign correction), t (..., 3). Without ``with_scale`` s = 1 (a rigid fit).
    """
    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if weights is None:
        weights = np.ones(source.shape[:-1])
    w = weights / np.maximum(weights.sum(axis=-1, keepdims=True), 1e-12)
    mean_s = np.einsum("...n,...ni->...i", w, source)
    mean_t = np.einsum("...n,...ni->...i", w, target)
    centred_s, centred_t = source - mean_s[..., None, :], target - mean_t[..., None, :]
    covariance = np.einsum("...n,...ni,...nj->...ij", w, centred_t, centred_s)
    u, singular, vt = np.linalg.svd(covariance)
    sign = np.sign(np.linalg.det(u @ vt))
    sign = np.where(sign == 0, 1.0, sign)
    d = np.ones(singular.shape)
    d[..., 2] = sign
    rotation = (u * d[..., None, :]) @ vt
    if with_scale:
        variance = np.einsum("...n,...ni,...ni->...", w, centred_s, centred_s)
        scale = (singular * d).sum(axis=-1) / np.maximum(variance, 1e-12)
    else:
        scale = np.ones(rotation.shape[:-2])
    translation = mean_t - scale[..., None] * np.einsum("...ij,...j->...i", rotation, mean_s)
    return scale, rotation, translation


@dataclass(frozen=True)
class RansacConfig:
    """RANSAC around the rigid Umeyama fit."""

    hypotheses: int = 128
    """Minimal samples drawn, all scored at once."""
    sample: int = 4
    """Correspondences per minimal sample (3 fix a rigid transform; 4 are steadier)."""
    threshold: float = 0.01
    """A correspondence within this distance (m) of the hypothesis's prediction is an inlier."""
    refits: int = 2
    """Least-squares refits on the inliers of the best hypothesis."""
    seed: int = 0


def ransac_rigid(
    source: np.ndarray, target: np.ndarray, config: RansacConfig | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, t, inliers) of the rigid transform mapping ``source`` (n, 3) onto ``target``
    (n, 3) that most correspondences agree with, refitted on those (``inliers`` (n,) bool)."""
    config = config or RansacConfig()
    n = len(source)
    if n < 3:
        raise ValueError(f"a rigid fit needs at least 3 correspondences, got {n}")
    rng = np.random.default_rng(config.seed)
    picks = np.stack([rng.choice(n, min(config.sample, n), replace=False) for _ in range(config.hypotheses)])
    _, rotation, translation = umeyama(source[picks], target[picks])
    residual = source @ rotation.transpose(0, 2, 1) + translation[:, None, :] - target  # (h, n, 3), by BLAS
    squared = np.einsum("hni,hni->hn", residual, residual)
    inliers = squared < config.threshold**2
    best = int(np.argmax(inliers.sum(axis=1) - 1e-3 * np.minimum(squared, config.threshold**2).mean(axis=1)))
    rotation, translation, inliers = rotation[best], translation[best], inliers[best]
    for _ in range(config.refits):
        if inliers.sum() < 3:
            break
        _, rotation, translation = umeyama(source[inliers], target[inliers])
        residual = ((source @ rotation.T + translation - target) ** 2).sum(axis=-1)
        inliers = residual < config.threshold**2
    return rotation, translation, inliers
