"""``clutter-shape templates``: build the category templates (mean training shapes)."""

from __future__ import annotations

import argparse
from pathlib import Path

from clutter_shape.errors import ClutterShapeError


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "templates",
        help="build the category templates (mean shape of each category's training models)",
        description="Average the training models of each category (signed distance fields, marching cubes, "
        "see docs/shape-estimation.md) into one watertight template mesh per category. Needs the "
        "'templates' extra: pip install 'clutter-shape[templates]'.",
    )
    parser.add_argument(
        "--library",
        help="the training library: a file, a built-in name (ycb, procedural) or several joined by '+' "
        "(default: ycb, the library of the shipped templates)",
    )
    parser.add_argument("--out", type=Path, help="output folder (default: the package's shipped templates)")
    parser.add_argument("--category", action="append", help="only this category (repeatable)")
    parser.add_argument(
        "--no-variants",
        action="store_true",
        help="skip the variant templates (e.g. bottle.sprayer, the mean of the procedural spray bottles)",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        import manifold3d  # noqa: F401
        import skimage  # noqa: F401
    except ImportError as exc:
        raise ClutterShapeError(
            f"building templates needs {exc.name}: pip install 'clutter-shape[templates]'"
        ) from None
    from clutter_shape.objects.categories import category_id
    from clutter_shape.objects.library import load_library
    from clutter_shape.shape.config import TemplateConfig
    from clutter_shape.shape.templates import (
        SHIPPED_TEMPLATES,
        build_templates,
        build_variant_templates,
        save_templates,
        template_info,
    )

    for name in args.category or []:
        category_id(name)
    library = load_library(args.library)
    config = TemplateConfig()
    templates, sources = build_templates(library, config, args.category)
    if not args.no_variants:
        variants, variant_sources = build_variant_templates(config, args.category)
        templates.update(variants)
        sources.update(variant_sources)
    out = args.out or SHIPPED_TEMPLATES
    save_templates(out, templates, template_info(config, sources, library))
    for name, template in templates.items():
        extent = "x".join(f"{e * 1000:.0f}" for e in template.extent)
        print(f"{name:<15} {len(template.vertices):>5} vertices  {extent:>14} mm  from {len(sources[name])} model(s)")
    print(f"{out}: {len(templates)} templates")
    return 0
