"""The layering (ARCHITECTURE.md): geometry at the bottom, no two packages importing each
other, evaluation apart from the predictors, ground truth attached to a cloud only on
request, and one renumbering of instance labels."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import numpy as np

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.predictions import renumbered_labels
from clutter_shape.dataset.reader import load_scene

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "clutter_shape"


def package_imports() -> dict[str, set[str]]:
    """Package -> the packages of ours it imports anywhere (function-level imports too)."""
    edges: dict[str, set[str]] = defaultdict(set)
    for path in PACKAGE.rglob("*.py"):
        package = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text())):
            names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
            names += [a.name for a in node.names] if isinstance(node, ast.Import) else []
            for name in names:
                parts = name.split(".")
                if parts[0] == "clutter_shape" and len(parts) > 1 and parts[1] != package:
                    edges[package].add(parts[1])
    return edges


def test_geometry_imports_nothing_of_ours():
    assert package_imports()["geometry"] <= {"errors"}


def test_no_two_packages_import_each_other():
    edges = package_imports()
    both = sorted({tuple(sorted((a, b))) for a in edges for b in edges[a] if a in edges.get(b, set())})
    assert both == []


def test_evaluation_and_the_readers_stay_apart_from_the_predictors():
    edges = package_imports()
    assert not edges["evaluation"] & {"segmentation", "shape", "pipeline", "report", "cli"}
    assert not edges["dataset"] & {"segmentation", "shape", "pose", "pipeline", "evaluation", "cli"}
    assert all("cli" not in targets for package, targets in edges.items() if package != "cli")


def test_a_fused_cloud_carries_the_truth_only_when_asked(ten_object_scene):
    scene = load_scene(ten_object_scene)
    assert np.all(fuse_scene(scene).labels == -1)
    labelled = fuse_scene(scene, with_labels=True)
    assert len(np.unique(labelled.labels[labelled.labels >= 0])) >= 5


def test_renumbering_keeps_the_listed_ids_in_order_and_drops_the_rest():
    labels = np.array([[3, -1, 7], [7, 5, 3]])
    assert renumbered_labels(labels, [7, 3]).tolist() == [[1, -1, 0], [0, -1, 1]]
    assert renumbered_labels(labels, []).tolist() == [[-1, -1, -1], [-1, -1, -1]]
    assert renumbered_labels(np.array([-1, 0]), [4]).tolist() == [-1, -1]


def test_one_renumbering_of_instance_labels():
    """The remap-array idiom appears in ``renumbered_labels`` alone."""
    users = [p for p in PACKAGE.rglob("*.py") if "remap[np.maximum(" in p.read_text()]
    assert [p.relative_to(PACKAGE).as_posix() for p in users] == ["dataset/predictions.py"]
