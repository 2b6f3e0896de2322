"""Which procedural bottles the bottle frame rule ("z towards the narrower end") turns cap down.

    python benchmarks/bottle_caps.py [--split train|heldout|all]

Every bottle generator builds its solid standing on z with the cap (or a sprayer's head) on
top (``objects.procedural.bottles``), so the generator's own up is the truth the spec's
"towards the cap" asks for. For each procedural bottle of the built-in library this takes
the frame the rule computes from the generated surface (``objects.canonical``) and prints
those whose z points down the generator's up, with their style, and the count per style.
A trigger sprayer's head can be wider than its base, so the narrower end is not always the
cap's; the fix the docs name (the cap at the end beside the neck) would move those frames,
which is why the library, the data and the models must be made again with it.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
import trimesh

from clutter_shape.objects.canonical import canonical_rotation
from clutter_shape.objects.library import load_library
from clutter_shape.objects.procedural import (
    _refined,  # the generator's own meshing
    bottles,
)

STYLES = {0: "round", 1: "detergent", 2: "sprayer"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=("train", "heldout", "all"), default="all")
    args = parser.parse_args()
    library = load_library("procedural")
    models = [m for m in library.models if m.category == "bottle" and m.procedural is not None]
    if args.split != "all":
        models = [m for m in models if ("_train_" in m.name) == (args.split == "train")]
    total, down = Counter(), Counter()
    for model in models:
        solid, _ = bottles.make_bottle(model.procedural.params, np.random.default_rng(0))
        vertices, faces = _refined(solid)
        vertices = vertices - 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        rows = canonical_rotation(trimesh.Trimesh(vertices, faces, process=False), "bottle")
        style = STYLES[round(model.procedural.params["style"])]
        total[style] += 1
        if rows[2, 2] < 0:  # canonical z against the generator's up
            down[style] += 1
            print(f"{model.name}: {style}, canonical z against the cap (z . up = {rows[2, 2]:.2f})")
    for style in STYLES.values():
        print(f"{style}: {down[style]} of {total[style]} cap down")


if __name__ == "__main__":
    main()
