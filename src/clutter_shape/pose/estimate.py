"""``EstimatedPose``: the pose of every segment from its observed points and predicted
category alone (no scene_objects.json, no masks), batched over a scene's segments."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from clutter_shape.geometry.transforms import make_transform, transform_points
from clutter_shape.objects.categories import category_id, get_category
from clutter_shape.objects.deformation import Deformation, deform_vertices
from clutter_shape.objects.symmetry import SIGNED_PERMUTATIONS, instance_group
from clutter_shape.pose.config import PoseEstimateConfig
from clutter_shape.pose.hypotheses import rotation_hypotheses
from clutter_shape.pose.icp import IcpProblem, point_subset, refine_poses_and_scales, template_samples
from clutter_shape.pose.joint_fit import CM, JointFitConfig, fit_pose_and_scale, template_bases
from clutter_shape.pose.losses import symmetric_targets
from clutter_shape.pose.model_io import load_pose_model
from clutter_shape.pose.network import CanonicalCoordNet
from clutter_shape.pose.rerank import explained_cost, flipped, turns_of
from clutter_shape.pose.rigid_fit import RansacConfig, ransac_rigid
from clutter_shape.pose.support import below_table_cost
from clutter_shape.pose.views import DepthView, free_space_cost
from clutter_shape.shape.config import EstimateConfig
from clutter_shape.shape.model_io import load_shape_model
from clutter_shape.shape.pose import FirstEstimate, Segment
from clutter_shape.shape.regressor import TemplateBank
from clutter_shape.shape.samples import fixed_count

REVOLVED = ("revolution", "opening", "mug", "bottle")
"""Frame rules whose z is an axis of revolution (or nearly: a bottle's body), which the search
also starts from (``pose.hypotheses.about_revolution_axis``)."""


def predict_coordinates(
    network: CanonicalCoordNet, clouds: list[np.ndarray], categories: list[int], count: int, seed: int, device: str
) -> tuple[np.ndarray, np.ndarray]:
    """(B, count, 3) observed points the network saw (``count`` of each cloud, repeats when
    fewer) and their predicted canonical coordinates, both float64 metres."""
    rng = np.random.default_rng(seed)
    points = np.stack([fixed_count(c, count, rng) for c in clouds]).astype(np.float32)
    with torch.no_grad():
        coords, _ = network(torch.from_numpy(points).to(device), torch.tensor(categories, device=device))
    return points.astype(np.float64), coords.double().cpu().numpy()


def network_poses(
    network: CanonicalCoordNet,
    clouds: list[np.ndarray],
    categories: list[int],
    count: int,
    config: PoseEstimateConfig,
    device: str,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """T_world_obj of each cloud from the network's coordinates alone (RANSAC, Umeyama), and
    the (B, count, 3) points the network saw with their predicted canonical coordinates."""
    observed, coords = predict_coordinates(network, clouds, categories, count, config.seed, device)
    return [fit_pose(o, c, config.ransac) for o, c in zip(observed, coords, strict=True)], observed, coords


def fit_pose(observed: np.ndarray, canonical: np.ndarray, config: RansacConfig) -> np.ndarray:
    """T_world_obj (4, 4) mapping the predicted ``canonical`` coordinates onto the
    ``observed`` world points ((n, 3) each) by RANSAC around the rigid Umeyama fit."""
    rotation, translation, _ = ransac_rigid(canonical, observed, config)
    return make_transform(rotation, translation)


class EstimatedPose:
    """A ``PoseSource`` from a trained canonical-coordinate network (default: the shipped
    one) and the category templates (default: the shipped shape model's)."""

    name = "estimated"

    def __init__(
        self,
        model: Path | None = None,
        config: PoseEstimateConfig | None = None,
        device: str = "cpu",
        bank: TemplateBank | None = None,
        scale_range: tuple[float, float] | None = None,
    ):
        self.views: list[DepthView] = []
        """The scene's depth images the hypotheses are checked against (``observing``)."""
        self.model = load_pose_model(model, device)
        self.config = config or PoseEstimateConfig()
        self.device = device
        if bank is None or scale_range is None:  # the templates the shipped shape model fits with
            shape, fitting = load_shape_model(None, device), EstimateConfig().refine
            bank, scale_range = shape.bank(fitting.samples, fitting.seed), shape.config.scale_range
        self.bank, self.scale_range = bank, scale_range
        self._samples: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        """The re-ranking's samples of each undeformed template (shared by ``observing`` copies)."""

    def observing(self, views: list[DepthView]) -> EstimatedPose:
        """This source for one scene: the same models, its hypotheses checked against ``views``
        (``pose.views``). Without views a hypothesis is scored on its points alone."""
        bound = copy.copy(self)
        bound.views = list(views)
        return bound

    def refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:
        """Poses and alpha fitted together to each segment's observed points, from the poses
        and the shape stage's alpha and eps: ``config.final`` says by which fit (ICP on every
        point, ``config.icp``; Adam on sampled points, ``config.joint_fit``; or both in turn)."""
        poses, scale = first.poses, first.scale
        if self.config.final in ("adam", "both"):
            poses, scale = self._adam_refit(first)
        if self.config.final in ("icp", "both"):
            poses, scale = self._icp_refit(first, poses, scale)
        return poses, scale

    def _icp_refit(
        self, first: FirstEstimate, poses: list[np.ndarray], scale: np.ndarray
    ) -> tuple[list[np.ndarray], np.ndarray]:
        """Each winner refined on all of its observed points (``pose.icp``), its eps held."""
        config = self.config.icp
        if config.iterations == 0 or not first.segments:
            return poses, scale
        problems, tied = [], []
        for k, (segment, key) in enumerate(zip(first.segments, first.keys, strict=True)):
            vertices, _ = deform_vertices(self.bank.vertices[key].numpy(), Deformation(surface=float(first.surface[k])))
            base, normals = template_samples(vertices, self.bank.faces[key].numpy(), config.samples, config.seed)
            problems.append(IcpProblem(point_subset(segment.points, config), base, normals))
            tied.append(get_category(self.bank.category_of(key)).symmetric)
        refined, alpha = refine_poses_and_scales(
            problems,
            np.stack(poses),
            np.array(scale, dtype=np.float64),
            config,
            self.scale_range,
            np.array(tied),
            first.scale_free,
            self.config.table,
        )
        return list(refined), alpha

    def _adam_refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:
        config = self.config.joint_fit
        if config.steps == 0:
            return first.poses, first.scale
        rng = np.random.default_rng(self.config.seed)
        observed: list[np.ndarray | None] = [None] * len(first.segments)
        for key in dict.fromkeys(first.keys):  # drawn template by template: the order the figures were made with
            for k, other in enumerate(first.keys):
                if other == key:
                    observed[k] = fixed_count(first.segments[k].points, config.points, rng)
        poses, scale, _ = fit_rows(
            self.bank,
            first.keys,
            observed,  # type: ignore[arg-type]
            np.stack(first.poses),
            first.scale,
            first.surface,
            config,
            self.scale_range,
            first.scale_free,
        )
        return list(poses), scale

    def poses(self, segments: list[Segment]) -> list[np.ndarray | None]:
        """T_world_obj of each segment (None below ``config.min_points`` observed points):
        every starting rotation fitted and scored (the fit's own score, ``config.agreement``
        times its disagreement with the network's coordinates, the free space of every view
        and the table), then the best few re-ranked on every point (``config.rerank``)."""
        usable = [k for k, s in enumerate(segments) if len(s.points) >= max(self.config.min_points, 3)]
        out: list[np.ndarray | None] = [None] * len(segments)
        if not usable:
            return out
        chosen = [segments[k] for k in usable]
        network: list[np.ndarray | None] = [None] * len(chosen)
        if self.config.network:
            network, observed, coords = network_poses(  # type: ignore[assignment]
                self.model.network,
                [s.points for s in chosen],
                [category_id(s.category) for s in chosen],
                self.model.config.input_points,
                self.config,
                self.device,
            )
        starts: list[tuple[int, np.ndarray]] = []  # (segment row, T start)
        for row, (segment, start) in enumerate(zip(chosen, network, strict=True)):
            extra = None
            if start is not None:
                extra = start[None, :3, :3]
                if self.config.network_turns:
                    extra = np.concatenate([extra, start[:3, :3] @ SIGNED_PERMUTATIONS[1:]])
            revolution = self.config.revolution_starts and get_category(segment.category).frame in REVOLVED
            roll = self.config.roll_starts and get_category(segment.category).frame == "banana"
            rotations = rotation_hypotheses(
                segment.points, instance_group(segment.category), extra, self.config.start_spacing, revolution, roll
            )
            centre = segment.points.mean(axis=0)
            for h, rotation in enumerate(rotations):
                translation = start[:3, 3] if (start is not None and h == 0) else centre
                starts.append((row, make_transform(rotation, translation)))
        fitted, alpha, score = search(self.bank, chosen, starts, self.config.search, self.scale_range, self.config.seed)
        free, table = self.config.free_space, self.config.table
        if (self.views and free.weight > 0) or table.weight > 0:
            keys = [chosen[row].category for row, _ in starts]
            surfaces = hypothesis_surfaces(self.bank, keys, np.stack(fitted), alpha, free.samples)
            if self.views and free.weight > 0:
                score = score + free.weight * free_space_cost(self.views, surfaces, free)
            if table.weight > 0:
                score = score + table.weight * below_table_cost(surfaces, table)
        if self.config.network and self.config.agreement > 0:
            rows = np.array([row for row, _ in starts])
            score = score + self.config.agreement * disagreement(
                np.stack(fitted), observed[rows], coords[rows], [chosen[r].category for r in rows]
            )
        rows_of = np.array([row for row, _ in starts])
        for row, k in enumerate(usable):
            mine = np.flatnonzero(rows_of == row)
            coordinates = (
                (observed[row], coords[row]) if self.config.network and self.config.rerank.agreement > 0 else None
            )
            out[k] = self._rerank(chosen[row], [fitted[i] for i in mine], alpha[mine], score[mine], coordinates)
        return out

    def _rerank(
        self,
        segment: Segment,
        fitted: list[np.ndarray],
        alpha: np.ndarray,
        score: np.ndarray,
        coordinates: tuple[np.ndarray, np.ndarray] | None,
    ) -> np.ndarray:
        """The pose of one segment from its fitted hypotheses and their search scores: the
        best, or with ``config.rerank`` the best few refined on every point and ranked again
        (``pose.rerank``), the network's ``coordinates`` (the points it saw, its canonical
        coordinates) weighed in as in the search."""
        config = self.config.rerank
        if config.candidates == 1:
            return fitted[int(np.argmin(score))]
        poses, scales, score = np.stack(fitted), np.asarray(alpha), np.asarray(score)
        if config.flips:  # the winner's turns join the picks, unless one of them repeats a pick
            winner = int(np.argmin(score))
            turned, turned_alpha = flipped(
                poses[winner], scales[winner], turns_of(get_category(segment.category).frame)
            )
            poses, scales = np.concatenate([poses, turned]), np.concatenate([scales, turned_alpha])
        group = instance_group(segment.category)
        rotations = poses[:, :3, :3]
        best_first = np.argsort(score, kind="stable")
        picks = group.distinct(rotations[: len(score)], config.distinct, best_first, config.candidates)
        # each of the winner's turns too, unless it repeats a pick
        picks = group.distinct(rotations, config.distinct, range(len(score), len(poses)), kept=picks)
        base, normals = self._template_samples(segment.category)
        tied = get_category(segment.category).symmetric
        icp = replace(self.config.icp, iterations=config.iterations, max_points=config.points)
        # The subset the ICP would draw, drawn once: every candidate fits and is scored on it.
        problem = IcpProblem(point_subset(segment.points, icp), base, normals)
        refined, scales = refine_poses_and_scales(
            [problem] * len(picks),
            poses[picks],
            scales[picks],
            icp,
            self.scale_range,
            np.full(len(picks), tied),
            True,
            self.config.table,
        )
        placed = transform_points(refined, base * scales[:, None])
        free, table = self.config.free_space, self.config.table
        cost = np.array([explained_cost(problem.observed, surface, config.cap) for surface in placed])
        cost += table.weight * below_table_cost(placed, table)
        if self.views and free.weight > 0:
            cost += free.weight * free_space_cost(self.views, placed[:, : free.samples], free)
        if coordinates is not None:
            seen, predicted = coordinates
            count = len(picks)
            cost += config.agreement * disagreement(
                refined,
                np.repeat(seen[None], count, 0),
                np.repeat(predicted[None], count, 0),
                [segment.category] * count,
            )
        return refined[int(np.argmin(cost))]

    def _template_samples(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """The ICP's samples and normals of template ``key`` undeformed (alpha 1, eps 0), cached."""
        cache = self._samples
        if key not in cache:
            icp = self.config.icp
            cache[key] = template_samples(
                self.bank.vertices[key].numpy(), self.bank.faces[key].numpy(), icp.samples, icp.seed
            )
        return cache[key]


def disagreement(
    poses: np.ndarray, observed: np.ndarray, coords: np.ndarray, categories: list[str], cap: float = 0.05
) -> np.ndarray:
    """(k,) mean squared distance (cm^2, each point's capped at ``cap`` m) between the canonical
    coordinates that each pose (k, 4, 4) gives the observed points (k, n, 3) and those the
    network predicted for them (k, n, 3), under each category's symmetry."""
    rotation, translation = poses[:, :3, :3], poses[:, :3, 3]
    placed = np.einsum("knj,kji->kni", observed - translation[:, None], rotation)  # R^T (p - t)
    groups = [instance_group(c) for c in categories]
    aligned = symmetric_targets(torch.from_numpy(coords), torch.from_numpy(placed), groups).numpy()
    squared = np.minimum(((aligned - coords) ** 2).sum(axis=-1), cap**2)
    return squared.mean(axis=1) * CM**2


def search(
    bank: TemplateBank,
    segments: list[Segment],
    starts: list[tuple[int, np.ndarray]],
    config: JointFitConfig,
    scale_range: tuple[float, float],
    seed: int,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The fitted pose, alpha (m, 3) and score (m,) (lower is better) of every start ((segment
    row, T start) pairs), from the undeformed template of the segment's category."""
    rng = np.random.default_rng(seed)
    sampled = [fixed_count(s.points, config.points, rng) for s in segments]
    count = len(starts)
    poses, alpha, score = fit_rows(
        bank,
        [segments[row].category for row, _ in starts],
        [sampled[row] for row, _ in starts],
        np.stack([start for _, start in starts]),
        np.ones((count, 3)),
        np.zeros(count),
        config,
        scale_range,
    )
    return list(poses), alpha, score


def hypothesis_surfaces(
    bank: TemplateBank, keys: list[str], poses: np.ndarray, alpha: np.ndarray, count: int
) -> np.ndarray:
    """(m, count, 3) world points on each hypothesis' template ``keys[i]`` stretched by
    ``alpha[i]`` (3,) and placed at ``poses[i]`` (4, 4): the template's fixed uniform samples."""
    base = template_bases(bank, keys, torch.zeros(len(keys), dtype=torch.float64)).numpy()[:, :count]
    local = base * alpha[:, None, :]
    return transform_points(poses, local)


def fit_rows(
    bank: TemplateBank,
    keys: list[str],
    observed: list[np.ndarray],
    poses: np.ndarray,
    scale: np.ndarray,
    surface: np.ndarray,
    config: JointFitConfig,
    scale_range: tuple[float, float],
    scale_free: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``pose.joint_fit.fit_pose_and_scale`` on numpy arrays: m rows, each of template ``keys[i]`` with its
    observed points (n, 3), starting pose (4, 4), alpha (3,) and eps: the fitted (m, 4, 4)
    poses, (m, 3) alpha and (m,) scores, every row in one batch (alpha held where not
    ``scale_free``)."""
    if not keys:
        return poses.copy(), scale.copy(), np.zeros(0)
    fitted, alpha, scores = fit_pose_and_scale(
        bank,
        keys,
        torch.from_numpy(np.stack(observed)),
        torch.from_numpy(poses),
        torch.from_numpy(scale),
        torch.from_numpy(surface),
        config,
        scale_range,
        scale_free,
    )
    return fitted.numpy(), alpha.numpy(), scores.numpy()
