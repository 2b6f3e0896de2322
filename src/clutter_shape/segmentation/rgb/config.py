"""Typed configuration of the RGB branch: the 2D network, its training, projection and merging."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from clutter_shape.segmentation.fused.config import FusionConfig


@dataclass(frozen=True)
class ImageNetConfig:
    """The Yolact-style network (``segmentation.rgb.network``)."""

    height: int = 240
    width: int = 320
    """Input size: the 640x480 views at half resolution."""
    use_depth: bool = True
    """Feed the view's depth as a fourth channel (the rig is RGB-D; depth separates
    objects of one colour that touch)."""
    use_normals: bool = True
    """Feed surface normals computed from depth as three more channels (flat faces against
    curved ones: boxes, cans and bottles of unseen instances are told apart by shape)."""
    normal_window: int = 1
    """Average the depth over this many pixels square (neighbours on the same surface only)
    before the normals are taken; 1 takes them raw. Raw normals of a `kinect` view are
    mostly noise (per-pixel noise of about 1.3 mm at 0.65 m against 2.2 mm between pixels):
    on a validation scene's five views the median angle between `kinect` and exact-depth
    normals is 19.9 degrees raw and 2.9 with a 5-pixel window (3: 5.9, 7: 1.9). A network
    trained with window 5 did not beat the shipped raw-normal one on validation (mAP 59.3 /
    50.4 / 30.5 on `kinect`, exact-depth and unseen-instance scenes, against 61.2 / 49.2 /
    34.0), so raw normals stay the default; the switch is here for sensors noisier still."""
    normal_depth_tolerance: float = 0.03
    """With ``normal_window`` > 1: neighbours further than this in depth (metres) from the
    centre pixel are another surface and stay out of its average, so object edges stay sharp
    (1 cm leaves out too much of the sensor's own noise: 4.6 degrees at window 5, against 2.9)."""
    channels: tuple[int, ...] = (24, 32, 64, 96, 128)
    """Backbone widths at strides 2, 4, 8, 16, 32."""
    fpn: int = 64
    """Width of the feature pyramid and the heads."""
    prototypes: int = 16
    """Yolact's k: prototype masks, computed at stride 2 (120x160)."""

    @property
    def input_channels(self) -> int:
        return 3 + int(self.use_depth) + 3 * int(self.use_normals)


@dataclass(frozen=True)
class ImageTrainConfig:
    """Training of the 2D network (``clutter-shape train segmentation --method rgb``)."""

    epochs: int = 14
    """The 2D mask AP of validation views still rose at 8 epochs. The shipped model trained 14
    on two renderings of the training scenes (`--train-also`): 1.9-2.4 min an epoch on 2 CPU
    cores, 41.1 min for the whole command (README; 1.5-1.7 min an epoch on a faster machine);
    an earlier model trained 20 on one rendering."""
    batch_size: int = 8
    learning_rate: float = 3e-3
    weight_decay: float = 1e-4
    max_train_scenes: int = 300
    val_scenes: int = 10
    min_pixels: int = 20
    """Instances with fewer visible pixels at the network's resolution are not targets."""
    hue_rotation: float = 0.5
    """Share of training views whose hues are rotated by a random angle. Held-out instances
    share shapes with the training ones, not colours (the yellow sugar box was taken for the
    yellow mustard bottle), so colour must not decide the category alone."""
    grayscale: float = 0.2
    """Share of training views shown in grey, for the same reason."""
    instance_recolour: float = 0.0
    """Share of training views in which every object gets a look of its own: a random hue
    rotation, saturation and brightness drawn per instance (``train.recolour_instances``).
    A view-wide rotation keeps objects' colours in step; per instance, no colour names a
    category. On the validation scenes 0.5 and 1.0 lost to 0 retrained on the same data
    (docs/rgb-segmentation.md), so it is off; 0 draws no random number for it."""
    mask_weight: float = 2.0
    size_weight: float = 0.1
    seed: int = 0
    device: str = "cpu"


@dataclass(frozen=True)
class DetectConfig:
    """Turning network outputs into masks (peaks, masks, NMS)."""

    score_threshold: float = 0.1
    max_detections: int = 40
    mask_threshold: float = 0.5
    nms_iou: float = 0.5
    """Fast NMS (Yolact): a detection whose mask overlaps a better one of its category by more is dropped."""
    min_pixels: int = 20


@dataclass(frozen=True)
class MergeConfig:
    """Masks to cloud partitions, and partitions merged across views (the paper's equation 1)."""

    erosion: int = 2
    """Pixels (at 640x480) eroded off every mask border, so labels do not bleed onto neighbours."""
    min_points: int = 20
    """Smaller partitions are dropped."""
    chamfer_threshold: float = 2e-4
    """h: partitions of one category closer than this (chamfer distance, m^2) are united
    (tuned on the validation split, see docs/rgb-segmentation.md)."""
    chamfer_samples: int = 256
    """Points of each side (up to twice as many, strided) over which a chamfer mean is taken,
    so merging stays fast."""
    across_categories: bool = False
    """Beyond the paper: unite close partitions of different categories too, the union taking
    the category its masks' scores favour. The paper's equation (False) keeps an object whose
    views disagree on its category as several instances. Tuned on the validation split with
    h and the erosion."""
    grow_radius: float = 0.01
    """After merging, a cloud point no instance holds (eroded borders, masks that fall short of
    the object) joins the instance of the nearest held point within this distance (m); 0 keeps
    such points unlabelled. The fused cloud holds object points only, so every point belongs
    to some object."""
    grow_rounds: int = 3
    """Growing is repeated this many times at most, so labels follow the surface rather than
    jumping gaps."""


@dataclass(frozen=True)
class NamingConfig:
    """The mask classifier that names each detected mask again from its crop
    (``segmentation.rgb.naming``), and its training on the ground-truth masks of the
    training views (``train segmentation --method rgb``, after the 2D network)."""

    crop: int = 48
    """Side of a mask's crop in pixels (the masks are 20-80 pixels across at 320x240)."""
    widths: tuple[int, ...] = (32, 64, 128, 128)
    """Channels of its four stride-2 stages (48 -> 3 pixels)."""
    hidden: int = 128
    dropout: float = 0.2
    epochs: int = 8
    views_per_step: int = 16
    """Training views per step; every ground-truth mask of at least ``min_pixels`` in them is an example."""
    learning_rate: float = 3e-3
    weight_decay: float = 1e-4
    min_pixels: int = 50
    """Masks with fewer pixels at the network's resolution are no training examples."""
    seed: int = 0


@dataclass(frozen=True)
class RGBSegConfig:
    network: ImageNetConfig = field(default_factory=ImageNetConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    naming: NamingConfig = field(default_factory=NamingConfig)
    fusion: FusionConfig | None = None
    """The affinity fusion's context layer (``segment --method fused``); None for the RGB branch."""

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> RGBSegConfig:
        def build(kind: type, values: dict) -> object:
            known = {f.name for f in fields(kind)}
            return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in known})

        # models from before normals, and from before their smoothing, lack the keys
        network = {"use_normals": False, "normal_window": 1, **data.get("network", {})}
        return cls(
            network=build(ImageNetConfig, network),  # type: ignore[arg-type]
            detect=build(DetectConfig, data.get("detect", {})),  # type: ignore[arg-type]
            merge=build(MergeConfig, data.get("merge", {})),  # type: ignore[arg-type]
            naming=build(NamingConfig, data.get("naming", {})),  # type: ignore[arg-type]
            fusion=build(FusionConfig, data["fusion"]) if data.get("fusion") else None,  # type: ignore[arg-type]
        )


FUSED_TRAIN = ImageTrainConfig(epochs=6, learning_rate=1e-3)
"""Training of the fused network (``train segmentation --method fused``): it starts from a
trained RGB network and its context layer starts as the identity, so it is fine-tuned, with
fewer epochs and a lower peak learning rate than the RGB network trained from scratch."""
