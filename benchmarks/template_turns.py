"""How far each forgiven half turn moves each shipped template, against ``TURN_TOLERANCE``.

    python benchmarks/template_turns.py [--templates DIR]

For every template and every half turn about a frame axis that its category's group forgives
(``shape.templates.half_turns_of``), the mean distance (mm) from the turned surface to the
surface (``templates.turn_distances``), and whether that turn is tried by training and
estimation (above ``TURN_TOLERANCE``). Sampling alone gives a floor of a millimetre or two;
a template that is not the same turned (a sprayer's head on one side) stands above it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from clutter_shape.shape.templates import TURN_TOLERANCE, load_templates, turn_distances

AXIS_OF = {(-1.0, -1.0, 1.0): "z", (-1.0, 1.0, -1.0): "y", (1.0, -1.0, -1.0): "x"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--templates", type=Path, help="a template folder (default: the shipped set)")
    args = parser.parse_args()
    print(f"half turns tried beyond {1000 * TURN_TOLERANCE:.1f} mm (mean distance, turned surface to surface)")
    for key, template in load_templates(args.templates).items():
        rows = [
            f"{AXIS_OF[tuple(turn)]} {1000 * d:.2f} mm{' (tried)' if d > TURN_TOLERANCE else ''}"
            for turn, d in turn_distances(template)
        ]
        print(f"{key}: {', '.join(rows) if rows else 'no forgiven half turn'}")


if __name__ == "__main__":
    main()
