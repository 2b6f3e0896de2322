"""`evaluate` scores held-out splits only, unless told: a split whose dataset.json says it was
simulated with the training instances, or with a training split's seed, is refused in one
line, and with --allow-seen every table and the JSON say it is not held out."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from clutter_shape.cli.main import main
from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.predictions import save_segmentation
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.evaluation.provenance import split_provenance
from clutter_shape.shape.estimate import segmentation_from_truth
from clutter_shape.sim.generate import generate_split


def oracle(split: Path, root: Path) -> Path:
    """Ground-truth segmentations of every scene of ``split`` under ``root/<split>``."""
    for scene_dir in scene_dirs(split):
        scene = load_scene(scene_dir)
        categories = {o.inst_id: o.category for o in scene.objects or []}
        save_segmentation(
            root / split.name / scene_dir.name, segmentation_from_truth(fuse_scene(scene, with_labels=True), categories)
        )
    return root


@pytest.fixture(scope="module")
def mixed_dataset(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny dataset (train seed 21, val seed 22 with the training instances) and two
    held-out-instance splits: one with the training split's seed, one with a fresh seed."""
    root = tmp_path_factory.mktemp("provenance") / "data"
    shutil.copytree(tiny_dataset, root)
    generate_split(root, "test_same_seed", scenes=1, objects=(3, 3), seed=21, progress=False)
    generate_split(root, "test", scenes=1, objects=(3, 3), seed=23, progress=False)
    return root


def test_the_dataset_record_says_which_splits_are_held_out(mixed_dataset: Path, tmp_path):
    assert split_provenance(mixed_dataset / "test").held_out
    assert "training instances" in split_provenance(mixed_dataset / "val").reason
    assert "seed 21 of the training split 'train'" in split_provenance(mixed_dataset / "test_same_seed").reason
    assert "training split" in split_provenance(mixed_dataset / "train").reason
    loose = tmp_path / "loose" / "scenes"  # no dataset.json: nothing says it is seen
    loose.mkdir(parents=True)
    assert split_provenance(loose).held_out


@pytest.mark.parametrize("split", ["val", "test_same_seed", "train"])
def test_evaluate_refuses_a_seen_split_in_one_line(mixed_dataset: Path, tmp_path, capsys, split):
    pred = oracle(mixed_dataset / split, tmp_path / "oracle")
    report = tmp_path / "r.json"
    assert main(["evaluate", str(mixed_dataset / split), "--pred", str(pred), "--json", str(report), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a held-out split" in err[0] and "--allow-seen" in err[0], err
    assert "dataset.json" in err[0] and not report.exists()


def test_allow_seen_scores_it_and_says_so(mixed_dataset: Path, tmp_path, capsys):
    pred = oracle(mixed_dataset / "val", tmp_path / "oracle")
    oracle(mixed_dataset / "test", pred)
    report = tmp_path / "r.json"
    splits = [str(mixed_dataset / "val"), str(mixed_dataset / "test")]
    argv = ["evaluate", *splits, "--pred", str(pred), "--json", str(report), "--allow-seen", "--quiet"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("NOT HELD OUT") == 1 and "val was simulated with the training instances" in out
    assert out.index("NOT HELD OUT") < out.index("Table II")
    seen = json.loads(report.read_text())["seen"]
    assert list(seen) == ["val"] and "training instances" in seen["val"]
    held_out = ["evaluate", str(mixed_dataset / "test"), "--pred", str(pred), "--json", str(report), "--quiet"]
    assert main(held_out) == 0 and "NOT HELD OUT" not in capsys.readouterr().out
    assert json.loads(report.read_text())["seen"] == {}
