"""``clutter-shape demo``: simulate a scene (or take one), predict it, score it where truth
exists and write DIR/report.html."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from clutter_shape.errors import ClutterShapeError

STAGES = ("scene", "predict", "score", "pictures", "report")


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "demo",
        help="simulate a scene (or take one), predict it and write DIR/report.html",
        description="Predict the objects of SCENE (a scene or capture folder; default: a freshly simulated "
        "10-object scene of held-out instances, DIR/scene/test/000000) with the shipped models, score them where "
        "the scene has truth, and write DIR/report.html: the views with their masks, the fused cloud, the "
        "estimated shapes and boxes beside the truth from three viewpoints, and the per-object and scene metrics. "
        "The prediction itself lands in DIR/pred, the report's pictures in DIR/figures.",
    )
    parser.add_argument("scene", type=Path, nargs="?", help="scene or capture folder (default: simulate one)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the report (and the simulated scene)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated scene (default %(default)s)")
    parser.add_argument("--objects", default="normal", help="objects of the simulated scene (default: normal, 10)")
    parser.add_argument("--pose", choices=("estimated", "known"), default="estimated")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def _simulate(out: Path, seed: int, objects: str) -> Path:
    from clutter_shape.objects.library import DEFAULT_SIMULATION_LIBRARY, absolute_library_spec
    from clutter_shape.sim.config import SimulationConfig
    from clutter_shape.sim.generate import generate_split, parse_object_range

    config = SimulationConfig()
    count = parse_object_range(objects, config.workspace.max_objects)
    library = absolute_library_spec(DEFAULT_SIMULATION_LIBRARY)
    generate_split(out, "test", 1, count, seed, library_path=library, config=config, progress=False)
    return out / "test" / "000000"


def run(args: argparse.Namespace) -> int:
    from clutter_shape.atomic_io import atomic_write
    from clutter_shape.dataset.cloud import fuse_scene
    from clutter_shape.dataset.reader import is_scene, load_scene
    from clutter_shape.pipeline import Pipeline, PipelineConfig
    from clutter_shape.report.html import report_html
    from clutter_shape.report.objects import object_rows, scene_table_iii
    from clutter_shape.viz.preview import VIEWPOINTS, masks_image, shapes_image

    if args.scene is not None and not is_scene(args.scene):
        raise ClutterShapeError(f"not a scene or capture folder: {args.scene}")
    if args.out.exists() and not args.out.is_dir():
        raise ClutterShapeError(f"--out {args.out} is a file; name a folder")
    bar = tqdm(total=len(STAGES), desc="demo", unit="stage", disable=args.quiet)
    bar.set_postfix_str("simulating a scene" if args.scene is None else "reading the scene")
    scene_dir = args.scene if args.scene is not None else _simulate(args.out / "scene", args.seed, args.objects)
    scene = load_scene(scene_dir)
    if args.pose == "known" and scene.objects is None:
        raise ClutterShapeError(f"{scene_dir}: --pose known needs scene_objects.json (true poses)")
    bar.update()
    bar.set_postfix_str("loading the models, predicting")
    prediction = Pipeline(PipelineConfig(pose=args.pose)).predict(scene)
    pred_dir = args.out / "pred"
    prediction.save(pred_dir)
    bar.update()
    bar.set_postfix_str("scoring")
    rows = object_rows(scene, prediction.objects)
    table_iii = scene_table_iii(scene_dir, pred_dir) if scene.objects is not None else None
    bar.update()
    bar.set_postfix_str("drawing")
    cloud = fuse_scene(scene, with_labels=scene.objects is not None)
    figures = [
        (
            "Views and masks",
            masks_image(scene, prediction.view_masks, prediction.segmentation, 400),
            "Every view with the 2D masks laid over it, each in the colour of the instance its points ended in "
            "(grey: masks no instance kept), and the fused cloud coloured by predicted instance.",
        )
    ]
    for name, eye in VIEWPOINTS.items():
        figures.append(
            (
                f"Shapes and boxes, {name}",
                shapes_image(scene, cloud, prediction.objects, 400, eye, boxes=True),
                "The observed cloud (by true instance where known), the estimated complete shapes with their "
                "boxes, and the true shapes with theirs; an estimate takes the colour of the nearest true object.",
            )
        )
    bar.update()
    seconds = prediction.seconds
    summary = [
        ("scene", str(scene_dir)),
        ("views", str(len(scene.views))),
        ("objects found", str(len(prediction.objects))),
        ("true objects", "-" if scene.objects is None else str(len(scene.objects))),
        ("pose", args.pose),
        ("time (s)", ", ".join(f"{k} {v:.2f}" for k, v in seconds.items())),
        ("prediction files", str(pred_dir)),
    ]
    page = report_html(f"clutter-shape demo: {scene.name}", summary, figures, rows, table_iii)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "figures").mkdir(exist_ok=True)
    for heading, image, _ in figures:  # the same pictures as files, to show elsewhere
        name = heading.lower().replace(",", "").replace(" ", "_")
        with atomic_write(args.out / "figures" / f"{name}.png") as handle:
            image.save(handle, format="PNG")
    with atomic_write(args.out / "report.html") as handle:
        handle.write(page.encode())
    bar.update()
    bar.close()
    f1 = "" if table_iii is None else f", Table III F1 {table_iii.overall['F1']:.1f}"
    print(f"{args.out / 'report.html'}: {len(prediction.objects)} objects{f1}")
    return 0
