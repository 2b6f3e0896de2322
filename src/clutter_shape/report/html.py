"""``report.html``: a scene's prediction on one self-contained page (images inlined as PNG
data, no scripts, no outside files), so it opens anywhere and can be mailed as it is."""

from __future__ import annotations

import base64
import html
import io

from PIL import Image

from clutter_shape.evaluation.box_pr import BoxPrecisionRecall
from clutter_shape.report.objects import ObjectRow

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1250px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
img { max-width: 100%; border: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f3f3; } td.text { text-align: left; }
.note { color: #666; font-size: 0.9em; }
"""


def png_data(image: Image.Image) -> str:
    """The image as a ``data:image/png;base64,...`` URI."""
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def _table(head: list[str], rows: list[list[str]], text_columns: int = 0) -> str:
    cells = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = []
    for row in rows:
        tds = "".join(
            f'<td class="text">{html.escape(c)}</td>' if k < text_columns else f"<td>{html.escape(c)}</td>"
            for k, c in enumerate(row)
        )
        body.append(f"<tr>{tds}</tr>")
    return f"<table><tr>{cells}</tr>{''.join(body)}</table>"


def _number(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def report_html(
    title: str,
    summary: list[tuple[str, str]],
    figures: list[tuple[str, Image.Image, str]],
    rows: list[ObjectRow],
    table_iii: BoxPrecisionRecall | None,
) -> str:
    """The page: a summary (label, value) table, the figures (heading, image, caption), the
    per-object table and, where the scene has truth, its Table III."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        _table(["", ""], [[k, v] for k, v in summary], text_columns=2),
    ]
    for heading, image, caption in figures:
        parts.append(f"<h2>{html.escape(heading)}</h2>")
        parts.append(f'<figure><img src="{png_data(image)}" alt="{html.escape(heading)}">')
        parts.append(f'<figcaption class="note">{html.escape(caption)}</figcaption></figure>')
    parts.append("<h2>Objects</h2>")
    truth = any(r.truth_id is not None for r in rows)
    head = ["id", "category", "score", "points", "extent (mm)"]
    if truth:
        head += ["true object", "box IoU", "rotation error (deg)", "translation error (mm)"]
    body = []
    for r in rows:
        row = [str(r.id), r.category, f"{r.score:.2f}", str(r.num_points), " x ".join(f"{v:.0f}" for v in r.extent_mm)]
        if truth:
            row += [
                "-" if r.truth_id is None else str(r.truth_id),
                _number(r.iou, 2),
                _number(r.rotation_deg),
                _number(r.translation_mm),
            ]
        body.append(row)
    parts.append(_table(head, body, text_columns=2))
    if truth:
        parts.append(
            '<p class="note">Rotation errors are symmetric-aware (spec section 4): a can turned about its '
            "axis is not wrong. Each object is paired with the true object of its category it overlaps most.</p>"
        )
    if table_iii is not None:
        r = table_iii.overall
        parts.append("<h2>Table III on this scene</h2>")
        parts.append(
            _table(
                ["mAP", "mAR", "F1", "AP10", "AP25", "AP50", "predictions", "ground truth"],
                [
                    [f"{r[k]:.1f}" for k in ("mAP", "mAR", "F1", "AP10", "AP25", "AP50")]
                    + [str(r["predictions"]), str(r["ground_truth"])]
                ],
            )
        )
        parts.append(
            '<p class="note">Precision and recall (%) at 3D box IoU 0.10..0.55, exact oriented boxes, as '
            "<code>clutter-shape evaluate</code> computes them.</p>"
        )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
