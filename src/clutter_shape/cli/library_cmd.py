"""``clutter-shape library``: list the models of an object library."""

from __future__ import annotations

import argparse

from tqdm import tqdm

from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.objects.library import DEFAULT_SIMULATION_LIBRARY, ObjectLibrary, load_library


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "library",
        help="list an object library's models, categories and splits",
        description="Load an object library, check every mesh (generating procedural ones on first use, then "
        "cached), and list it: a table of models per category and instance split, then one line per model.",
    )
    parser.add_argument(
        "--library",
        default=DEFAULT_SIMULATION_LIBRARY,
        help="a library file (YAML/JSON), a built-in name (ycb, procedural), or several joined by '+' "
        f"(default: {DEFAULT_SIMULATION_LIBRARY}, what simulate uses)",
    )
    parser.add_argument("--summary", action="store_true", help="only the table per category")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def summary_table(library: ObjectLibrary) -> str:
    """Models per category, by source (the parts of a mixed library) and split (train, test, both)."""
    sources = list(dict.fromkeys(m.source or library.name for m in library.models))
    columns = [(source, split) for source in sources for split in ("train", "test", "both")]
    counts = {(c, col): 0 for c in CATEGORY_NAMES for col in columns}
    for model in library.models:
        counts[(model.category, (model.source or library.name, model.split))] += 1
    used = [col for col in columns if any(counts[(c, col)] for c in CATEGORY_NAMES)]
    names = [f"{source[:10]}/{split}" for source, split in used]
    width = max(10, *(len(n) for n in names))
    lines = [f"{'category':<9} " + " ".join(f"{n:>{width}}" for n in names)]
    for category in CATEGORY_NAMES:
        if any(counts[(category, col)] for col in used):
            lines.append(f"{category:<9} " + " ".join(f"{counts[(category, col)]:>{width}}" for col in used))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    library = load_library(args.library)
    print(f"library {library.name} {library.version}: {len(library.models)} models")
    print(summary_table(library))
    if args.summary:
        return 0
    print(f"\n{'obj_id':>6}  {'category':<9} {'split':<6} {'source':<10} {'extent (mm)':<16} name")
    models = tqdm(library.models, desc="load meshes", unit="model", disable=args.quiet, leave=False)
    for model in models:
        extent = "x".join(f"{e * 1000:.0f}" for e in library.mesh(model).extent)
        tqdm.write(
            f"{model.obj_id:>6}  {model.category:<9} {model.split:<6} {model.source or library.name:<10} "
            f"{extent:<16} {model.name}"
        )
    return 0
