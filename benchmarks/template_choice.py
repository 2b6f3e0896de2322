"""Which template ``estimate`` kept for each instance of a category with template variants,
against the kind of shape the instance really is.

    clutter-shape estimate data_unseen/val --segmentation gt --out pred/unseen/val --quiet
    python benchmarks/template_choice.py data_unseen/val pred/unseen/val [more prediction folders]

With known poses (``--pose known``) each estimated object carries its ground-truth
instance's pose, which names the instance. A procedural instance's kind is the variant
whose generator parameter it has (``TemplateConfig.variants``: a bottle of style 2 is a
``bottle.sprayer``), any other procedural one the category's main template, and a YCB or
user mesh "mesh" (its kind is unknown). Prints, per prediction folder, a row per
(category, kind) with the templates chosen.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.shape.config import TemplateConfig


def procedural_kinds(split_dir: Path) -> dict[str, str]:
    """Template key of the kind of every procedural model in the dataset's library."""
    variants = TemplateConfig().variants
    manifest = json.loads((split_dir.parent / "dataset.json").read_text())
    kinds = {}
    for model in manifest["library"]["models"]:
        params = (model.get("procedural") or {}).get("params")
        if params is None:
            continue
        own = [v.key for v in variants if v.matches(model["category"], params)]
        kinds[model["name"]] = own[0] if own else model["category"]
    return kinds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="the simulated split (with its dataset.json one folder up)")
    parser.add_argument("pred", type=Path, nargs="+", help="estimate output folders of that split (known poses)")
    args = parser.parse_args()
    categories = {v.category for v in TemplateConfig().variants}
    kinds = procedural_kinds(args.split)
    for pred in args.pred:
        chosen: Counter = Counter()
        for scene_dir in scene_dirs(args.split):
            objects_file = pred / scene_dir.name / "objects.json"
            if not objects_file.is_file():
                continue
            truth = load_scene(scene_dir).objects or []
            for entry in json.loads(objects_file.read_text())["objects"]:
                if entry["category"] not in categories:
                    continue
                pose = np.asarray(entry["T_world_obj"])
                match = min(truth, key=lambda o: float(np.abs(o.T_world_obj - pose).max()))
                kind = kinds.get(match.source_model, "mesh")
                template = entry.get("deformation", {}).get("template", entry["category"])
                chosen[(entry["category"], kind, template)] += 1
        print(f"{pred}:")
        print("| category | kind | instances | templates chosen |")
        print("|---|---|---|---|")
        for category, kind in sorted({(c, k) for c, k, _ in chosen}):
            counts = {t: n for (c, k, t), n in chosen.items() if (c, k) == (category, kind)}
            listed = ", ".join(f"{t} {n}" for t, n in sorted(counts.items()))
            print(f"| {category} | {kind} | {sum(counts.values())} | {listed} |")


if __name__ == "__main__":
    main()
