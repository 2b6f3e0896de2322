"""``EstimatedPose``: the pose of every segment from its observed points and predicted
category alone (no scene_objects.json, no masks), batched over a scene's segments."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from clutter_shape.geometry.transforms import make_transform
from clutter_shape.objects.categories import category_id, get_category
from clutter_shape.pose.config import PoseEstimateConfig
from clutter_shape.pose.hypotheses import rotation_hypotheses
from clutter_shape.pose.joint_fit import CM, JointFitConfig, fit_pose_and_scale
from clutter_shape.pose.losses import symmetric_targets
from clutter_shape.pose.model_io import load_pose_model
from clutter_shape.pose.network import CanonicalCoordNet
from clutter_shape.pose.rigid_fit import RansacConfig, ransac_rigid
from clutter_shape.shape.config import EstimateConfig
from clutter_shape.shape.model_io import load_shape_model
from clutter_shape.shape.pose import FirstEstimate, Segment
from clutter_shape.shape.regressor import TemplateBank
from clutter_shape.shape.samples import fixed_count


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
        self.model = load_pose_model(model, device)
        self.config = config or PoseEstimateConfig()
        self.device = device
        if bank is None or scale_range is None:  # the templates the shipped shape model fits with
            shape, fitting = load_shape_model(None, device), EstimateConfig().refine
            bank, scale_range = shape.bank(fitting.samples, fitting.seed), shape.config.scale_range
        self.bank, self.scale_range = bank, scale_range

    def refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:
        """Poses and alpha fitted together to each segment's observed points, from the poses
        and the shape stage's alpha and eps (``config.joint_fit``); one batch per template."""
        config = self.config.joint_fit
        if config.steps == 0:
            return first.poses, first.scale
        segments, keys, surface = first.segments, first.keys, first.surface
        poses, scale = list(first.poses), first.scale.copy()
        rng = np.random.default_rng(self.config.seed)
        for key in dict.fromkeys(keys):
            rows = [k for k, other in enumerate(keys) if other == key]
            observed = torch.from_numpy(np.stack([fixed_count(segments[k].points, config.points, rng) for k in rows]))
            fitted, alpha, _ = fit_pose_and_scale(
                self.bank,
                key,
                observed,
                torch.from_numpy(np.stack([poses[k] for k in rows])),
                torch.from_numpy(scale[rows]),
                torch.from_numpy(surface[rows]),
                config,
                self.scale_range,
            )
            for row, k in enumerate(rows):
                poses[k] = fitted[row].numpy()
                scale[k] = alpha[row].numpy()
        return poses, scale

    def network_poses(self, segments: list[Segment]) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """T_world_obj of each segment from the network's coordinates alone (RANSAC, Umeyama),
        and the (B, n, 3) points the network saw with their predicted canonical coordinates."""
        observed, coords = predict_coordinates(
            self.model.network,
            [s.points for s in segments],
            [category_id(s.category) for s in segments],
            self.model.config.input_points,
            self.config.seed,
            self.device,
        )
        return [fit_pose(o, c, self.config.ransac) for o, c in zip(observed, coords, strict=True)], observed, coords

    def poses(self, segments: list[Segment]) -> list[np.ndarray | None]:
        """T_world_obj of each segment (None below ``config.min_points`` observed points):
        the fit from all its starting rotations that scores best, the fit's own score plus
        ``config.agreement`` times its disagreement with the network's coordinates."""
        usable = [k for k, s in enumerate(segments) if len(s.points) >= max(self.config.min_points, 3)]
        out: list[np.ndarray | None] = [None] * len(segments)
        if not usable:
            return out
        chosen = [segments[k] for k in usable]
        network: list[np.ndarray | None] = [None] * len(chosen)
        if self.config.network:
            network, observed, coords = self.network_poses(chosen)  # type: ignore[assignment]
        starts: list[tuple[int, np.ndarray]] = []  # (segment row, T start)
        for row, (segment, start) in enumerate(zip(chosen, network, strict=True)):
            extra = None if start is None else start[None, :3, :3]
            rotations = rotation_hypotheses(segment.points, get_category(segment.category).symmetry, extra)
            centre = segment.points.mean(axis=0)
            for h, rotation in enumerate(rotations):
                translation = start[:3, 3] if (start is not None and h == 0) else centre
                starts.append((row, make_transform(rotation, translation)))
        fitted, score = search(self.bank, chosen, starts, self.config.search, self.scale_range, self.config.seed)
        if self.config.network and self.config.agreement > 0:
            rows = np.array([row for row, _ in starts])
            score = score + self.config.agreement * disagreement(
                np.stack(fitted), observed[rows], coords[rows], [chosen[r].category for r in rows]
            )
        best: dict[int, int] = {}
        for i, (row, _) in enumerate(starts):
            if row not in best or score[i] < score[best[row]]:
                best[row] = i
        for row, k in enumerate(usable):
            out[k] = fitted[best[row]]
        return out


def disagreement(
    poses: np.ndarray, observed: np.ndarray, coords: np.ndarray, categories: list[str], cap: float = 0.05
) -> np.ndarray:
    """(k,) mean squared distance (cm^2, each point's capped at ``cap`` m) between the canonical
    coordinates that each pose (k, 4, 4) gives the observed points (k, n, 3) and those the
    network predicted for them (k, n, 3), under each category's symmetry."""
    rotation, translation = poses[:, :3, :3], poses[:, :3, 3]
    placed = np.einsum("knj,kji->kni", observed - translation[:, None], rotation)  # R^T (p - t)
    ids = torch.tensor([category_id(c) for c in categories])
    aligned = symmetric_targets(torch.from_numpy(coords), torch.from_numpy(placed), ids).numpy()
    squared = np.minimum(((aligned - coords) ** 2).sum(axis=-1), cap**2)
    return squared.mean(axis=1) * CM**2


def search(
    bank: TemplateBank,
    segments: list[Segment],
    starts: list[tuple[int, np.ndarray]],
    config: JointFitConfig,
    scale_range: tuple[float, float],
    seed: int,
) -> tuple[list[np.ndarray], np.ndarray]:
    """The fitted pose and score (lower is better) of every start ((segment row, T start)
    pairs); the starts of one category's template fitted in one batch."""
    rng = np.random.default_rng(seed)
    sampled = [fixed_count(s.points, config.points, rng) for s in segments]
    score = np.full(len(starts), np.inf)
    fitted = [start for _, start in starts]
    for category in dict.fromkeys(s.category for s in segments):
        rows = [i for i, (row, _) in enumerate(starts) if segments[row].category == category]
        observed = torch.from_numpy(np.stack([sampled[starts[i][0]] for i in rows]))
        poses, _, scores = fit_pose_and_scale(
            bank,
            category,
            observed,
            torch.from_numpy(np.stack([starts[i][1] for i in rows])),
            torch.ones(len(rows), 3, dtype=torch.float64),
            torch.zeros(len(rows), dtype=torch.float64),
            config,
            scale_range,
        )
        for j, i in enumerate(rows):
            fitted[i], score[i] = poses[j].numpy(), float(scores[j])
    return fitted, score
