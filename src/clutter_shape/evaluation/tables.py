"""The paper's tables in Markdown."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.pose_eval import METRICS
from clutter_shape.objects.categories import CATEGORY_NAMES

CLUTTER_LEVELS = {(5, 15): "Random", (5, 5): "Easy", (10, 10): "Normal", (15, 15): "Hard"}
"""Table columns by the split's objects per scene (dataset.json)."""


def clutter_level(split_dir: Path) -> str:
    """ "Random", "Easy", "Normal" or "Hard" from the split's settings, else the split's name."""
    manifest = split_dir.parent / "dataset.json"
    try:
        settings = json.loads(manifest.read_text())["splits"][split_dir.name]
        return CLUTTER_LEVELS.get(tuple(settings["objects"]), split_dir.name)
    except (OSError, KeyError, TypeError, ValueError):
        return split_dir.name


def segmentation_table(results: dict[str, dict[str, dict]]) -> str:
    """Table II: ``results[method][column] = {"mAP", "AP25", "AP50"}`` (0..1) -> Markdown, in %."""
    if not results:
        raise ClutterShapeError("nothing to tabulate")
    columns = _columns(results)
    head = "| Method | " + " | ".join(f"{c} mAP | {c} AP25 | {c} AP50" for c in columns) + " |"
    rule = "|---|" + "---|" * (3 * len(columns))
    rows = []
    for method, by_column in results.items():
        cells = []
        for column in columns:
            r = by_column.get(column)
            cells += ["-"] * 3 if r is None else [f"{100 * r[k]:.2f}" for k in ("mAP", "AP25", "AP50")]
        rows.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows])


def _columns(results: dict[str, dict[str, dict]]) -> list[str]:
    order = ["Random", "Easy", "Normal", "Hard"]
    return sorted({c for r in results.values() for c in r}, key=lambda c: (order.index(c) if c in order else 9, c))


def chamfer_table(
    results: dict[str, dict[str, float]], counts: dict[str, dict[str, tuple[int, int]]] | None = None
) -> str:
    """Table I: ``results[method][column]`` = chamfer distance (mm^2) -> Markdown. With
    ``counts[method][column]`` = (true positives, ground-truth instances), each cell says
    how many instances its mean is over."""
    if not results:
        raise ClutterShapeError("nothing to tabulate")
    columns = _columns(results)  # type: ignore[arg-type]
    head = "| Deformation | " + " | ".join(columns) + " |"
    rule = "|---|" + "---|" * len(columns)

    def cell(method: str, column: str) -> str:
        value = results[method].get(column, np.nan)
        if not np.isfinite(value):
            return "-"
        count = (counts or {}).get(method, {}).get(column)
        return f"{value:.2f}" if count is None else f"{value:.2f} ({count[0]}/{count[1]})"

    rows = [f"| {method} | " + " | ".join(cell(method, c) for c in columns) + " |" for method in results]
    return "\n".join([head, rule, *rows])


def _split_rows(results: dict[str, dict[str, dict]], names: tuple[str, ...], last: str, cells) -> str:
    """Markdown with a row per (method, split column) of ``results[method][column]``: the
    header ``names`` and ``last``, the row's cells from ``cells(result)`` (one string)."""
    if not results:
        raise ClutterShapeError("nothing to tabulate")
    columns = _columns(results)
    head = "| Method | Split | " + " | ".join(names) + f" | {last} |"
    rule = "|---|---|" + "---|" * (len(names) + 1)
    rows = [
        f"| {method} | {column} | {cells(by_column[column])} |"
        for method, by_column in results.items()
        for column in columns
        if column in by_column
    ]
    return "\n".join([head, rule, *rows])


def pose_table(results: dict[str, dict[str, dict]]) -> str:
    """Pose accuracy: ``results[method][column]`` = ``PoseAccuracy.to_json()`` -> Markdown,
    a row per (method, column), the shares of true positives with those of all ground truth
    in brackets."""

    def cells(r: dict) -> str:
        shares = " | ".join(f"{r['of_true_positives'][m]:.1f} ({r['of_ground_truth'][m]:.1f})" for m in METRICS)
        return f"{shares} | {r['true_positives']} / {r['ground_truth']}"

    return _split_rows(results, METRICS, "TP / GT", cells)


def pose_category_table(results: dict[str, dict[str, dict]], metric: str = "10deg5cm") -> str:
    """One pose metric per category: ``results[method][column]`` = ``PoseAccuracy.to_json()``
    -> Markdown, a row per (method, column), the share of each category's ground truth (%)
    within ``metric`` and the mean over categories."""
    names = tuple(
        n for n in CATEGORY_NAMES if any(n in r["per_category"] for c in results.values() for r in c.values())
    )

    def cells(r: dict) -> str:
        shares = [
            f"{r['per_category'][n]['of_ground_truth'][metric]:.1f}" if n in r["per_category"] else "-" for n in names
        ]
        return " | ".join(shares) + f" | {r['category_mean_of_ground_truth'][metric]:.1f}"

    return _split_rows(results, names, "mean", cells)


BOX_COLUMNS = ("mAP", "mAR", "F1", "AP10", "AP25", "AP50")


def box_table(results: dict[str, dict[str, dict]]) -> str:
    """Table III: ``results[method][column]`` = ``BoxPrecisionRecall.to_json()["overall"]``
    -> Markdown, a row per (method, column): precision and recall at 3D box IoU (%)."""

    def cells(r: dict) -> str:
        return " | ".join(f"{r[name]:.2f}" for name in BOX_COLUMNS) + f" | {r['predictions']} / {r['ground_truth']}"

    return _split_rows(results, BOX_COLUMNS, "predictions / GT", cells)
