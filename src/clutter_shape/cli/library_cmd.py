"""``clutter-shape library``: list the models of an object library."""

from __future__ import annotations

import argparse

from clutter_shape.objects.library import load_library


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "library",
        help="list an object library's models, categories and splits",
        description="Load an object library (default: the built-in YCB one), check every mesh, and list it.",
    )
    parser.add_argument("--library", help="library file (YAML/JSON); default: the built-in YCB library")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    library = load_library(args.library)
    print(f"library {library.name} {library.version}: {len(library.models)} models")
    print(f"{'obj_id':>6}  {'category':<9} {'split':<6} {'extent (mm)':<20} name")
    for model in library.models:
        extent = "x".join(f"{e * 1000:.0f}" for e in library.mesh(model).extent)
        print(f"{model.obj_id:>6}  {model.category:<9} {model.split:<6} {extent:<20} {model.name}")
    return 0
