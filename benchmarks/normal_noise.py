"""How far the RGB branch's normals of a noisy view lie from those of the same view with
exact depth, raw and after ``smooth_depth`` at several windows and depth tolerances.

    python benchmarks/normal_noise.py data/val/000000 data_ideal/val/000000

The two scene folders must be the same scene under two sensors (same seed and index, e.g.
``simulate --sensor kinect`` and ``--sensor ideal``). Prints the median and mean angle
(degrees) over the pixels where both views have a normal; ``ImageNetConfig.normal_window``
quotes these figures for validation scene 000000.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from clutter_shape.segmentation.rgb.config import ImageNetConfig
from clutter_shape.segmentation.rgb.data import depth_normals, scene_view_images, smooth_depth


def _depths(scene: Path, config: ImageNetConfig) -> tuple[torch.Tensor, torch.Tensor]:
    views = scene_view_images(scene, config)
    depth = torch.from_numpy(np.stack([v.depth for v in views]).astype(np.float32)).unsqueeze(1)
    return depth, torch.tensor([v.focal for v in views], dtype=torch.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("noisy", type=Path, help="scene folder simulated with the noisy sensor")
    parser.add_argument("exact", type=Path, help="the same scene with exact depth")
    args = parser.parse_args()
    config = ImageNetConfig()
    noisy, focal = _depths(args.noisy, config)
    exact, _ = _depths(args.exact, config)
    print("| window | tolerance (m) | median angle (deg) | mean angle (deg) |")
    print("|---|---|---|---|")
    for window in (1, 3, 5, 7, 9):
        for tolerance in (0.01, 0.03) if window > 1 else (0.03,):
            a = depth_normals(smooth_depth(noisy, window, tolerance), focal)
            b = depth_normals(smooth_depth(exact, window, tolerance), focal)
            both = (a.norm(dim=1) > 0) & (b.norm(dim=1) > 0)
            angle = torch.rad2deg(torch.acos((a * b).sum(dim=1).clamp(-1, 1)))[both]
            print(f"| {window} | {tolerance:g} | {float(angle.median()):.1f} | {float(angle.mean()):.1f} |")


if __name__ == "__main__":
    main()
