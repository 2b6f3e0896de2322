"""The fit of pose and box-cage scale to the observed points, and the search over starting
rotations that it makes possible (beyond the network).

The network's pose comes from correspondences it guessed point by point; the deformed
template says where the surface really is. A few Adam steps move rotation (a turn
exp(omega) after the start), translation and log alpha together so that every observed
point lies on the deformed template (the one-sided fit of ``shape.refine``: the unseen side
must not pull), with a prior that keeps alpha near where it started, which settles what
the views do not show. Shape and pose help each other: a wrong size tilts the pose to fit,
a wrong tilt stretches the size; fitted together neither has to.

The fit converges from about 15-20 degrees away. Each instance therefore starts from several
rotations (``pose.hypotheses``: the network's, the principal axes of its points, upright),
all fitted at once, and the one whose template explains the points best is kept: the
observed -> surface distance plus the capped surface -> observed distance of
``shape.refine.template_fit`` (a surface where nothing was seen, within the cap, costs).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from clutter_shape.geometry.chamfer import squared_distances
from clutter_shape.objects.categories import get_category
from clutter_shape.shape.deform import deform
from clutter_shape.shape.refine import explained, tied_alpha
from clutter_shape.shape.regressor import TemplateBank

CM = 100.0


@dataclass(frozen=True)
class JointFitConfig:
    """Steps and priors of one fit."""

    steps: int = 30
    """Adam steps; 0 keeps the starting pose and scale."""
    learning_rate: float = 0.02
    """For the rotation (rad), translation (dm) and log alpha alike."""
    scale_prior: float = 1.0
    """Weight of the squared change of log alpha against the mean squared point-to-surface
    distance (cm^2)."""
    points: int = 256
    """Observed points per instance (sampled with repeats when fewer)."""
    grown_weight: float = 1.0
    grown_cap: float = 0.01
    """The score of a fit (lower is better): observed -> surface plus ``grown_weight`` times
    the surface -> observed squared distance capped at ``grown_cap`` (m)."""


def axis_angle_matrix(omega: torch.Tensor) -> torch.Tensor:
    """(k, 3, 3) rotations exp([omega]_x) of (k, 3) axis-angle vectors (Rodrigues)."""
    angle = omega.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    axis = omega / angle
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    cross = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(-1, 3, 3)
    sin, cos = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(cross)
    return eye + sin * cross + (1 - cos) * cross @ cross


def template_surface(bank: TemplateBank, key: str) -> torch.Tensor:
    """(V + S, 3) float64: the template's vertices, then fixed samples on its surface (the
    vertices come first so ``deform`` finds the true bounds)."""
    vertices = bank.vertices[key].double()
    samples = bank.samplers[key](vertices[None])[0]
    return torch.cat([vertices, samples])


def template_bases(bank: TemplateBank, keys: list[str], surface: torch.Tensor) -> torch.Tensor:
    """(k, S, 3) float64: the fixed surface samples of each row's template ``keys[i]``, deformed
    by its eps ``surface[i]`` with alpha 1 (for a fixed eps, deform(x; alpha, eps) = alpha *
    deform(x; 1, eps)). Every template has the same S samples, so rows of any templates stack."""
    rows_of: dict[str, list[int]] = {}
    for i, key in enumerate(keys):
        rows_of.setdefault(key, []).append(i)
    bases: list[torch.Tensor | None] = [None] * len(keys)
    for key, rows in rows_of.items():
        template, count = template_surface(bank, key), len(bank.vertices[key])
        ones = torch.ones(len(rows), 3, dtype=torch.float64)
        deformed = deform(template, ones, surface[rows].double())[:, count:]
        for j, row in enumerate(rows):
            bases[row] = deformed[j]
    return torch.stack(bases)  # type: ignore[arg-type]


def fit_pose_and_scale(
    bank: TemplateBank,
    keys: list[str],
    observed: torch.Tensor,
    pose: torch.Tensor,
    scale: torch.Tensor,
    surface: torch.Tensor,
    config: JointFitConfig,
    scale_range: tuple[float, float],
    scale_free: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fitted (k, 4, 4) T_world_obj, (k, 3) alpha and (k,) score of k fits, row i of template
    ``keys[i]``, all in one batch (each step's cost is mostly fixed, so one batch of every
    template's rows is several times faster than a batch per template; Adam acts per element,
    so the rows do not interact).

    observed : (k, n, 3) world points; pose : (k, 4, 4) starts; scale, surface : alpha (k, 3)
    and eps (k,) to start from, eps held fixed, and alpha too unless ``scale_free``.
    """
    observed, pose = observed.double(), pose.double()
    rotation0, translation0 = pose[:, :3, :3], pose[:, :3, 3]
    start_log = scale.double().log()
    omega = torch.zeros_like(translation0).requires_grad_(True)
    shift = torch.zeros_like(translation0).requires_grad_(True)  # dm, world frame
    log_alpha = start_log.clone().requires_grad_(scale_free)
    with torch.no_grad():
        base = template_bases(bank, keys, surface)
    symmetric = torch.tensor([get_category(bank.category_of(key)).symmetric for key in keys])
    low, high = torch.tensor(scale_range, dtype=torch.float64).log()

    def alpha_of(log_alpha: torch.Tensor) -> torch.Tensor:
        alpha = log_alpha.clamp(low, high).exp()
        return torch.where(symmetric[:, None], tied_alpha(alpha, True), alpha)

    def placed(omega: torch.Tensor, shift: torch.Tensor, log_alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The observed points in the canonical frame and the deformed surface samples, cm."""
        rotation = rotation0 @ axis_angle_matrix(omega)
        canonical = (observed - (translation0 + shift / 10.0)[:, None]) @ rotation  # R^T (p - t)
        return canonical * CM, alpha_of(log_alpha)[:, None, :] * base * CM

    if config.steps:
        free = [omega, shift, log_alpha] if scale_free else [omega, shift]
        optimizer = torch.optim.Adam(free, lr=config.learning_rate)
        for _ in range(config.steps):
            canonical, samples = placed(omega, shift, log_alpha)
            with torch.no_grad():  # the nearest sample of each point; the gradient flows through the pair
                nearest = squared_distances(canonical.float(), samples.float()).argmin(dim=2)
            partner = torch.gather(samples, 1, nearest[..., None].expand(-1, -1, 3))
            fit = (canonical - partner).square().sum(dim=-1).mean(dim=1)
            prior = config.scale_prior * (log_alpha - start_log).square().sum(dim=1)
            loss = (fit + prior).sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        canonical, samples = placed(omega, shift, log_alpha)
        score = explained(squared_distances(canonical, samples).clamp(min=0.0), config.grown_weight, config.grown_cap)
        fitted = pose.clone()
        u, _, vt = torch.linalg.svd(rotation0 @ axis_angle_matrix(omega))  # back onto SO(3) exactly
        fitted[:, :3, :3] = u @ vt
        fitted[:, :3, 3] = translation0 + shift / 10.0
        return fitted, alpha_of(log_alpha), score
