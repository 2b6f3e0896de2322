"""Test-time fitting of the box-cage parameters to the observed points (beyond the paper).

The regressor's estimate is a good start but shrinks eps towards zero (from a partial view
eps is uncertain, and the mean is the safe guess). A few Adam steps then move the free
parameters of the head (alpha and/or eps) so that the deformed template passes through the
observed points: the loss is the mean squared distance from each observed point to the
sampled surface (one-sided: the unseen side is not observed, so it must not pull), plus a
prior that keeps the parameters near the network's estimate, which settles what the view
does not show. Every learnt head is refined the same way, so Table I stays a fair comparison.

Where a category has several templates (``shape.templates``), each is fitted and
``template_fit`` scores the result: the fit term both ways, the surface-to-observation side
capped (the unseen back of any template is far from every observed point, alike for all
templates), so a template that grows parts where nothing was seen (a sprayer head on a
plain bottle) loses, and one that misses parts that were seen loses too.
"""

from __future__ import annotations

import torch

from clutter_shape.geometry.chamfer import squared_distances
from clutter_shape.objects.categories import get_category
from clutter_shape.shape.config import DeformMode, RefineFitConfig, TemplateChoiceConfig
from clutter_shape.shape.deform import SurfaceSampler
from clutter_shape.shape.regressor import TemplateBank, deformed_samples

CM = 100.0


def refine_parameters(
    bank: TemplateBank,
    keys: list[str],
    observed: torch.Tensor,
    scale: torch.Tensor,
    surface: torch.Tensor,
    mode: DeformMode,
    config: RefineFitConfig,
    scale_range: tuple[float, float],
    surface_range: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Refined (k, 3) alpha and (k,) eps for k instances, row i fitted with template ``keys[i]``.

    observed : (k, n, 3) observed points in the canonical frames (metres). Every row is fitted
    in one batch: the templates' samplers draw the same count from one stream, so each step
    places the same random samples on every template and the rows do not interact (Adam acts
    per element), as if each template's rows were fitted alone.
    """
    if mode == "none" or config.steps == 0:
        return scale, surface
    start_log, start_eps = scale.log().detach(), surface.detach()
    log_alpha = start_log.clone().requires_grad_(mode in ("full", "scale"))
    eps = start_eps.clone().requires_grad_(mode in ("full", "surface"))
    free = [p for p in (log_alpha, eps) if p.requires_grad]
    optimizer = torch.optim.Adam(free, lr=config.learning_rate)
    symmetric = torch.tensor([get_category(bank.category_of(key)).symmetric for key in keys], device=scale.device)
    groups: dict[str, list[int]] = {}
    for row, key in enumerate(keys):
        groups.setdefault(key, []).append(row)
    order = torch.tensor([row for rows in groups.values() for row in rows], device=scale.device)
    restore = torch.argsort(order)
    generator = torch.Generator().manual_seed(config.seed)
    count = bank.samplers[keys[0]].count
    observed_cm = observed * CM
    for _ in range(config.steps):
        alpha = torch.where(symmetric[:, None], tied_alpha(log_alpha.exp(), True), log_alpha.exp())
        draw = SurfaceSampler.draw(count, generator)
        parts = [deformed_samples(bank, key, alpha[rows], eps[rows], draw=draw) for key, rows in groups.items()]
        surface_points = torch.cat(parts)[restore] * CM
        with torch.no_grad():  # the nearest sample of each point; the gradient flows through the pair
            nearest = squared_distances(observed_cm, surface_points).argmin(dim=2)
        partner = torch.gather(surface_points, 1, nearest[..., None].expand(-1, -1, 3))
        fit = (observed_cm - partner).square().sum(dim=-1).mean(dim=1)
        prior = (log_alpha - start_log).square().sum(dim=1) + (eps - start_eps).square()
        loss = (fit + config.prior * prior).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        low, high = torch.tensor(scale_range).log()
        alpha = log_alpha.clamp(low, high).exp()
        alpha = torch.where(symmetric[:, None], tied_alpha(alpha, True), alpha)
        return alpha.detach(), eps.clamp(-surface_range, surface_range).detach()


def template_fit(
    bank: TemplateBank,
    key: str,
    observed: torch.Tensor,
    scale: torch.Tensor,
    surface: torch.Tensor,
    config: TemplateChoiceConfig,
) -> torch.Tensor:
    """(k,) how badly template ``key`` deformed by (scale, surface) explains each instance's
    observed points (k, n, 3): mean squared distance observed -> surface plus ``config.weight``
    times the mean of the surface -> observed squared distance capped at ``config.cap``
    (cm^2). Lower is better; only compared between templates of one category."""
    generator = torch.Generator().manual_seed(config.seed)
    with torch.no_grad():
        surface_points = deformed_samples(bank, key, scale, surface, generator) * CM
        return explained(torch.cdist(observed * CM, surface_points).square(), config.weight, config.cap)


def explained(squared: torch.Tensor, weight: float, cap: float) -> torch.Tensor:
    """(k,) the score of ``template_fit`` from the squared distances (k, n, S) (cm^2) between
    the observed points and the surface samples: observed -> surface plus ``weight`` times
    the surface -> observed distance capped at ``cap`` (m)."""
    seen = squared.min(dim=2).values.mean(dim=1)
    grown = squared.min(dim=1).values.clamp(max=(cap * CM) ** 2).mean(dim=1)
    return seen + weight * grown


def tied_alpha(alpha: torch.Tensor, symmetric: bool) -> torch.Tensor:
    """``alpha`` (k, 3) with alpha_x = alpha_y (their mean) for a rotationally symmetric
    category, whose x and y are any two directions across its axis."""
    if not symmetric:
        return alpha
    tied = 0.5 * (alpha[:, 0] + alpha[:, 1])
    return torch.stack([tied, tied, alpha[:, 2]], dim=1)
