"""Draw the README picture of procedural instances: per category, training and held-out ones.

    python tools/procedural_sheet.py [--per-category 2] [--out docs/images/procedural_instances.png]

Each tile is one instance of the built-in procedural library (undeformed), rendered alone
with the simulator's own renderer and texture path; the top rows are training instances,
the bottom rows held-out ones (wider parameter ranges).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from clutter_shape.bullet import pybullet as pb
from clutter_shape.geometry.camera import Camera, look_at
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.deformation import Deformation
from clutter_shape.objects.instance import instance_geometry
from clutter_shape.objects.library import load_library
from clutter_shape.sim.physics import create_visual_shape
from clutter_shape.sim.render import Light, render

TILE = 200


def tile(client: int, geometry, texture_path: str, label: str) -> Image.Image:
    pb.resetSimulation(physicsClientId=client)
    shape = create_visual_shape(client, geometry, (1.0, 1.0, 1.0))
    body = pb.createMultiBody(0, -1, shape, physicsClientId=client)
    texture = pb.loadTexture(texture_path, physicsClientId=client)
    pb.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=client)
    radius = float(np.linalg.norm(geometry.extent)) / 2
    distance = radius / np.tan(np.deg2rad(17)) + 0.02
    eye = distance * np.array([np.cos(np.deg2rad(-60)), np.sin(np.deg2rad(-60)), 0.0])
    eye = eye * np.cos(np.deg2rad(30)) + np.array([0.0, 0.0, distance * np.sin(np.deg2rad(30))])
    rotation, translation = look_at(eye, np.zeros(3))
    focal = TILE / 2 / np.tan(np.deg2rad(20))
    K = np.array([[focal, 0, TILE / 2 - 0.5], [0, focal, TILE / 2 - 0.5], [0, 0, 1.0]])
    image = render(client, Camera(K, rotation, translation, TILE, TILE), 0.01, 3.0, Light(ambient=0.55, diffuse=0.45))
    rgb = np.where((image.body < 0)[..., None], 255, image.rgb).astype(np.uint8)
    picture = Image.fromarray(rgb)
    ImageDraw.Draw(picture).text((4, 2), label, fill=(0, 0, 0))
    return picture


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-category", type=int, default=2, help="instances of each split per category")
    parser.add_argument("--out", type=Path, default=Path("docs/images/procedural_instances.png"))
    args = parser.parse_args()
    library = load_library("procedural")
    client = pb.connect(pb.DIRECT)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for split in ("train", "test"):
            for k in range(args.per_category):
                row = []
                for category in CATEGORY_NAMES:
                    model = [m for m in library.models if m.category == category and m.split == split][k]
                    geometry = instance_geometry(library, model, Deformation())
                    path = str(Path(tmp) / f"{model.obj_id}.png")
                    geometry.texture.save(path)
                    label = f"{category} ({'held-out' if split == 'test' else 'train'})"
                    row.append(tile(client, geometry, path, label))
                rows.append(row)
    pb.disconnect(physicsClientId=client)
    sheet = Image.new("RGB", (TILE * len(CATEGORY_NAMES), TILE * len(rows)), "white")
    for r, row in enumerate(rows):
        for c, picture in enumerate(row):
            sheet.paste(picture, (TILE * c, TILE * r))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.out, optimize=True)
    print(f"{args.out}: {len(rows)} rows of {len(CATEGORY_NAMES)} categories")


if __name__ == "__main__":
    main()
