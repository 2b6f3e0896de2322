"""Settings of the pose stage, one dataclass per step (one place per default)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from clutter_shape.config_json import JsonSettings
from clutter_shape.pose.icp import IcpConfig
from clutter_shape.pose.joint_fit import JointFitConfig
from clutter_shape.pose.rerank import RerankConfig
from clutter_shape.pose.rigid_fit import RansacConfig
from clutter_shape.pose.support import TableConfig
from clutter_shape.pose.views import FreeSpaceConfig


@dataclass(frozen=True)
class PoseNetConfig(JsonSettings):
    """The canonical-coordinate network (``pose.network``)."""

    input_points: int = 256
    """Observed points the network sees per instance (sampled with repeats when fewer)."""
    neighbours: int = 10
    channels: tuple[int, ...] = (48, 48, 96)
    """Widths of the EdgeConv blocks (DGCNN, Wang et al. 2019). With 10 neighbours a training
    step of 32 instances takes about 0.4 s on 2 cores, (64, 64, 128) with 16 about 1.3 s."""
    global_width: int = 384
    head_width: int = 256
    category_width: int = 32
    """Width of the learnt category embedding joined to every point's features."""


@dataclass(frozen=True)
class PoseTrainConfig(JsonSettings):
    """Training of the canonical-coordinate network on the instances of simulated scenes."""

    epochs: int = 60
    """The shipped model's run: 44.3% of the validation instances within 10 deg 5 cm from the
    network alone after 60 epochs, 38.6% after 30 (docs/pose.md)."""
    batch_size: int = 32
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    max_train_scenes: int = 300
    val_scenes: int = 10
    min_points: int = 20
    augment_yaw: bool = True
    """Turn each instance about the world's vertical by a random angle (the canonical
    coordinates stay): a pile looks the same turned about gravity, not tilted."""
    augment_jitter: float = 0.001
    """Gaussian noise (m) on the observed points."""
    augment_drop: float = 0.3
    """Up to this fraction of an instance's points, the ones beyond a random plane, is cut
    away (a segmentation that misses part of an object, an occluder)."""
    seed: int = 0
    device: str = "cpu"


DIRECT_TRAIN = PoseTrainConfig(epochs=30)
"""Training of the FS-Net-style baseline (``pose.direct``, ``train direct-pose``): the pose
network's instances, augmentation and schedule, 30 epochs (not tuned: 11.4 min on 2 cores)."""


@dataclass(frozen=True)
class PoseEstimateConfig:
    """How ``EstimatedPose`` turns the network's coordinates into a pose."""

    ransac: RansacConfig = field(default_factory=RansacConfig)
    network: bool = True
    """Start the search from the network's pose too, and score every fit by its agreement with
    the network's coordinates (False: the geometric starts and the fit's score alone)."""
    agreement: float = 3.0
    """Weight of that disagreement (cm^2, per point capped at 5 cm) against the fit's score.
    Chosen on the 20 `data/val` scenes with the shipped network and 64 search points (share
    within 10 deg 5 cm, ground-truth segments): 52.2% at 1, 52.7% at 3; with 128 points
    49.5% at 0.2, 50.5% at 1, 51.1% at 3 (docs/pose.md)."""
    network_turns: bool = True
    """Start the search also from the network's rotation turned onto each of its own axes
    (the 23 other proper signed permutations): its axes are mostly right, their directions
    (a mug's handle, a bottle's cap) often not."""
    start_spacing: float = 1.0
    """Degrees (under the instance's group) within which a start repeats an earlier one and is
    dropped: the fit converges from 15-20 degrees, so closer starts mostly cost time."""
    revolution_starts: bool = True
    """Start cans, cups, bowls, mugs and bottles also about the axis of revolution that their
    points' normals meet, every 45 degrees."""
    roll_starts: bool = True
    """Start bananas also rolled about their chord (the points' longest direction), every 30
    degrees."""
    search: JointFitConfig = field(
        default_factory=lambda: JointFitConfig(steps=15, learning_rate=0.03, scale_prior=0.1, points=64)
    )
    """The short fit from every starting rotation (``pose.hypotheses``); the best-scored wins."""
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)
    """Every fitted hypothesis drawn into the scene's depth images (``pose.views``): surface
    in front of the measured depth adds to its score (when the source observes the views)."""
    rerank: RerankConfig = field(default_factory=RerankConfig)
    """The search's best few hypotheses refined on every point and ranked again (``pose.rerank``)."""
    table: TableConfig = field(default_factory=TableConfig)
    """Surface below the table top (world z = 0) costs every hypothesis and pulls the final
    ICP back up (``pose.support``)."""
    joint_fit: JointFitConfig = field(default_factory=JointFitConfig)
    """The final fit of the winner with the shape stage's alpha (``shape.estimate``), by Adam
    on sampled points (``final`` adam or both)."""
    icp: IcpConfig = field(default_factory=IcpConfig)
    """The final refinement on every observed point (``pose.icp``; ``final`` icp or both)."""
    final: Literal["adam", "icp", "both"] = "icp"
    """Which final fit places the winner: ``both`` runs Adam's, then ICP from it."""
    min_points: int = 20
    """Segments with fewer observed points get no pose (``estimate`` skips them)."""
    seed: int = 0
