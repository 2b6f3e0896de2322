"""Table I broken down by category, from the JSON that ``evaluate --json`` writes.

    clutter-shape evaluate data/test --pred pred_shape/full --name Ours --json eval.json
    python benchmarks/shape_per_category.py eval.json

Prints, per method and split, the mean chamfer distance (mm^2) over the true positives of
each category and how many there are, so one hard instance (a held-out mesh far from its
template) shows instead of hiding in the mean. ``--without CATEGORY`` adds the mean over the
other categories.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, nargs="+", help="JSON files written by evaluate --json")
    parser.add_argument("--without", help="also print the mean over every category but this one")
    args = parser.parse_args()
    for path in args.results:
        for method, splits in json.loads(path.read_text()).get("shape", {}).items():
            for split, table in splits.items():
                per: dict[str, list[float]] = defaultdict(list)
                for instance in table["instances"]:
                    per[instance["category"]].append(instance["CD_mm2"])
                line = f"{method} / {split}: {table['CD_mm2']:.2f} over {len(table['instances'])}"
                if args.without:
                    rest = [v for c, values in per.items() if c != args.without for v in values]
                    line += f"; without {args.without}: {np.mean(rest):.2f} over {len(rest)}"
                print(line)
                print("  " + ", ".join(f"{c} {np.mean(v):.1f} ({len(v)})" for c, v in sorted(per.items())))


if __name__ == "__main__":
    main()
