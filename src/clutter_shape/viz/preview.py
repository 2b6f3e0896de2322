"""One-picture summaries of a scene: its views and fused cloud, its predicted masks and
instances, or its estimated shapes."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from clutter_shape.dataset.predictions import Segmentation, ViewMaskSet
from clutter_shape.dataset.reader import SceneData
from clutter_shape.geometry.camera import Camera, look_at
from clutter_shape.geometry.pointcloud import FusedCloud
from clutter_shape.geometry.projection import project_to_view
from clutter_shape.viz.splat import label_palette, splat_points

UNLABELLED = (150, 150, 150)
OBLIQUE = (0.55, -0.55, 0.6)
"""Where the default virtual camera stands (m), looking at the workspace's middle."""
VIEWPOINTS = {"oblique": OBLIQUE, "from the other side": (-0.55, 0.55, 0.6), "from above": (0.02, -0.05, 0.95)}
"""The report's viewpoints of the shapes."""


def cloud_camera(width: int, height: int, eye: tuple[float, float, float] = OBLIQUE) -> Camera:
    """A virtual camera at ``eye`` that frames the 0.4 m workspace."""
    focal = 1.3 * width
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])
    rotation, translation = look_at(np.array(eye, dtype=np.float64), np.array([0.0, 0.0, 0.03]))
    return Camera(K, rotation, translation, width, height)


def box_edge_points(pose: np.ndarray, extent: np.ndarray, per_edge: int = 40) -> np.ndarray:
    """(12 per_edge, 3) world points along the 12 edges of an oriented box (T_world_obj, extent)."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]) * extent
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    t = np.linspace(0.0, 1.0, per_edge)[:, None]
    local = np.concatenate([corners[a] + t * (corners[b] - corners[a]) for a, b in edges])
    return local @ pose[:3, :3].T + pose[:3, 3]


def cloud_image(cloud: FusedCloud, width: int, height: int, eye: tuple[float, float, float] = OBLIQUE) -> np.ndarray:
    """(h, w, 3) uint8 picture of the cloud, coloured by ground-truth instance when labelled."""
    if np.any(cloud.labels >= 0):
        palette = label_palette(int(cloud.labels.max()) + 1)
        colors = np.where(cloud.labels[:, None] >= 0, palette[np.maximum(cloud.labels, 0)], UNLABELLED)
    else:
        colors = cloud.colors
    return splat_points(cloud_camera(width, height, eye), cloud.points, colors.astype(np.uint8), radius=1)


def preview_image(scene: SceneData, cloud: FusedCloud, tile_width: int = 400) -> Image.Image:
    """The scene's views and its fused cloud in a grid of 3 columns, each tile captioned."""
    tile_height = round(tile_width * scene.views[0].camera.height / scene.views[0].camera.width)
    tiles = [
        (Image.fromarray(view.rgb).resize((tile_width, tile_height), Image.BILINEAR), f"view {view.view_id}")
        for view in scene.views
    ]
    tiles.append((Image.fromarray(cloud_image(cloud, tile_width, tile_height)), f"fused cloud, {len(cloud)} points"))
    return _grid(tiles, tile_width, tile_height)


def _caption(draw: ImageDraw.ImageDraw, x: int, y: int, caption: str) -> None:
    draw.rectangle([x, y, x + 8 + 7 * len(caption), y + 16], fill=(255, 255, 255))
    draw.text((x + 4, y + 2), caption, fill=(0, 0, 0))


def shapes_image(
    scene: SceneData,
    cloud: FusedCloud,
    estimates: list,
    tile_width: int = 400,
    eye: tuple[float, float, float] = OBLIQUE,
    boxes: bool = False,
) -> Image.Image:
    """Observed cloud, estimated complete shapes and true complete shapes side by side, seen
    from ``eye``, each object in the colour of the ground-truth instance nearest to its
    estimated frame (grey without truth); with ``boxes``, each shape's box drawn too."""
    from clutter_shape.geometry.transforms import transform_points

    width, height = tile_width, round(tile_width * 0.75)
    camera = cloud_camera(width, height, eye)
    objects = scene.objects or []
    palette = label_palette(max((o.inst_id for o in objects), default=0) + 1)
    centres = np.array([o.T_world_obj[:3, 3] for o in objects]).reshape(-1, 3)

    def colour_of(pose: np.ndarray) -> np.ndarray:
        if not len(centres):
            return np.array(UNLABELLED, dtype=np.uint8)
        return palette[objects[int(np.argmin(np.linalg.norm(centres - pose[:3, 3], axis=1)))].inst_id]

    def coloured(points: np.ndarray, colour: np.ndarray, pose: np.ndarray, extent: np.ndarray) -> tuple:
        """The shape's points in its colour and, with ``boxes``, its box's edges darker."""
        colours = np.repeat(np.asarray(colour, dtype=np.uint8)[None], len(points), axis=0)
        if not boxes:
            return points, colours
        edges = box_edge_points(pose, np.asarray(extent))
        dark = np.repeat((0.45 * np.asarray(colour)).astype(np.uint8)[None], len(edges), axis=0)
        return np.concatenate([points, edges]), np.concatenate([colours, dark])

    estimated = [coloured(e.shape_points, colour_of(e.T_world_obj), e.T_world_obj, e.extent) for e in estimates]
    truth = [
        coloured(
            transform_points(o.T_world_obj, scene.gt_shapes[o.inst_id]), palette[o.inst_id], o.T_world_obj, o.extent
        )
        for o in objects
    ]
    panels = [(cloud_image(cloud, width, height, eye), f"observed cloud, {len(cloud)} points")]
    for parts, caption in ((estimated, f"estimated shapes ({len(estimated)})"), (truth, f"true shapes ({len(truth)})")):
        if not parts and caption.startswith("true") and scene.objects is None:
            continue  # a capture has no truth to draw
        if parts:
            points = np.concatenate([p for p, _ in parts])
            colors = np.concatenate([c for _, c in parts])
        else:
            points, colors = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
        panels.append((splat_points(camera, points, colors, radius=2), caption))  # 4096 points an object: wider splats
    canvas = Image.new("RGB", (len(panels) * width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for index, (tile, caption) in enumerate(panels):
        canvas.paste(Image.fromarray(tile), (index * width, 0))
        _caption(draw, index * width, 0, caption)
    return canvas


def masks_image(scene: SceneData, masks: ViewMaskSet, segmentation: Segmentation, tile_width: int = 400) -> Image.Image:
    """Every view with its predicted masks laid over it, and the cloud coloured by predicted
    instance. A mask takes the colour of the instance most of its cloud points ended in, so
    one object has one colour in every view and in the cloud; masks no instance kept are grey."""
    palette = label_palette(max(len(segmentation.instance_category), 1))
    tiles = []
    for k, view in enumerate(scene.views):
        labels = masks.labels[k].astype(np.int64)
        colour = np.full((len(masks.category) + 1, 3), UNLABELLED, dtype=np.uint8)
        seen = project_to_view(segmentation.points, view.camera, view.depth)
        visible = np.flatnonzero(seen.visible & (segmentation.instance >= 0))
        mask_of = labels.reshape(-1)[seen.pixels[visible]]
        for m in np.flatnonzero(masks.view == k):
            members = segmentation.instance[visible[mask_of == m]]
            if len(members):
                colour[m] = palette[np.bincount(members).argmax()]
        covered = labels >= 0
        border = covered & (
            (np.roll(labels, 1, 0) != labels) | (np.roll(labels, 1, 1) != labels)
        )  # mask outlines, drawn dark
        rgb = view.rgb.astype(np.float32)
        rgb[covered] = 0.3 * rgb[covered] + 0.7 * colour[labels[covered]]
        rgb[border] = 30
        tile_height = round(tile_width * view.camera.height / view.camera.width)
        image = Image.fromarray(rgb.astype(np.uint8)).resize((tile_width, tile_height), Image.BILINEAR)
        confident = int(np.sum((masks.view == k) & (masks.score >= 0.3)))
        tiles.append((image, f"view {view.view_id}: {int(np.sum(masks.view == k))} masks, {confident} scored >= 0.3"))
    tile_height = tiles[0][0].height
    colours = np.where(
        segmentation.instance[:, None] >= 0, palette[np.maximum(segmentation.instance, 0)], UNLABELLED
    ).astype(np.uint8)
    cloud = splat_points(cloud_camera(tile_width, tile_height), segmentation.points, colours, radius=1)
    tiles.append((Image.fromarray(cloud), f"merged: {len(segmentation.instance_category)} instances"))
    return _grid(tiles, tile_width, tile_height)


def _grid(tiles: list[tuple[Image.Image, str]], tile_width: int, tile_height: int, columns: int = 3) -> Image.Image:
    rows = (len(tiles) + columns - 1) // columns
    canvas = Image.new("RGB", (columns * tile_width, rows * tile_height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for index, (tile, caption) in enumerate(tiles):
        x, y = (index % columns) * tile_width, (index // columns) * tile_height
        canvas.paste(tile, (x, y))
        _caption(draw, x, y, caption)
    return canvas
