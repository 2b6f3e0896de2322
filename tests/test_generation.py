"""Generating splits: determinism, parallel workers, resuming, dataset.json."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from clutter_shape.dataset import layout
from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.sim.generate import generate_split, parse_object_range


def tree_hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != layout.DATASET_JSON
    }


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("serial") / "data"
    generate_split(root, "train", scenes=2, objects=(5, 6), seed=3, progress=False)
    return root


def test_same_seed_gives_byte_identical_files_with_any_worker_count(serial_run, tmp_path):
    parallel = tmp_path / "data"
    generate_split(parallel, "train", scenes=2, objects=(5, 6), seed=3, workers=2, progress=False)
    first, second = tree_hashes(serial_run), tree_hashes(parallel)
    assert len(first) > 40
    assert first == second
    assert (serial_run / layout.DATASET_JSON).read_bytes() == (parallel / layout.DATASET_JSON).read_bytes()


def test_other_seed_gives_other_scenes(serial_run, tmp_path):
    other = tmp_path / "data"
    generate_split(other, "train", scenes=1, objects=(5, 6), seed=4, progress=False)
    name = "train/000000/scene_objects.json"
    assert tree_hashes(other)[name] != tree_hashes(serial_run)[name]


def test_dataset_json_records_the_contract(serial_run):
    manifest = json.loads((serial_run / layout.DATASET_JSON).read_text())
    assert manifest["format"] == "clutter-shape/2"
    assert manifest["categories"] == list(CATEGORY_NAMES)
    assert manifest["rig"]["width"] == 640 and manifest["rig"]["depth_scale"] == 0.1
    assert manifest["library"]["name"] == "ycb" and len(manifest["library"]["models"]) >= 30
    assert manifest["splits"]["train"] == {"scenes": 2, "objects": [5, 6], "seed": 3, "instances": "train"}
    assert manifest["simulation"]["gt_shape_points"] >= 4096


def test_rerun_skips_complete_scenes_and_clears_stale_temporaries(serial_run):
    split = serial_run / "train"
    stale = split / f"{layout.TMP_PREFIX}000005-999999999"
    stale.mkdir()
    (stale / "half.png").write_bytes(b"")
    before = {p: p.stat().st_mtime_ns for p in split.rglob("*") if p.is_file() and stale not in p.parents}
    assert generate_split(serial_run, "train", scenes=2, objects=(5, 6), seed=3, progress=False) == []
    assert not stale.exists()
    assert {p: p.stat().st_mtime_ns for p in split.rglob("*") if p.is_file()} == before


def test_a_split_keeps_its_settings(serial_run):
    with pytest.raises(ClutterShapeError, match="other settings"):
        generate_split(serial_run, "train", scenes=2, objects=(5, 6), seed=9, progress=False)
    with pytest.raises(ClutterShapeError, match="other settings"):
        generate_split(serial_run, "train", scenes=2, objects=(5, 6), seed=3, instances="test", progress=False)


def test_test_splits_default_to_held_out_instances(tmp_path):
    generate_split(tmp_path / "d", "test_easy", scenes=1, objects=(5, 5), seed=5, progress=False)
    manifest = json.loads((tmp_path / "d" / layout.DATASET_JSON).read_text())
    assert manifest["splits"]["test_easy"]["instances"] == "test"
    objects = json.loads((tmp_path / "d" / "test_easy" / "000000" / layout.SCENE_OBJECTS).read_text())
    test_or_held = {m["name"] for m in manifest["library"]["models"] if m["split"] in ("test", "both")}
    assert {o["source_model"] for o in objects["instances"]} <= test_or_held


def test_killed_run_resumes_to_the_same_files(serial_run, tmp_path):
    """SIGKILL in the middle of a run leaves only complete scenes; a rerun completes the split."""
    out = tmp_path / "data"
    command = [sys.executable, "-m", "clutter_shape.cli.main", "simulate", str(out), "--split", "train"]
    command += ["--scenes", "2", "--objects", "5-6", "--seed", "3", "--library", "ycb", "--quiet"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "train" / "000000").is_dir() and time.monotonic() < deadline:
            if process.poll() is not None:
                break
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the run and its workers, as a closed terminal would
        process.wait()
    assert (out / "train" / "000000").is_dir(), "the first scene never appeared"
    complete = [p for p in (out / "train").iterdir() if not p.name.startswith(layout.TMP_PREFIX)]
    reference = tree_hashes(serial_run)
    for scene in complete:  # whatever is in place is whole and final
        prefix = f"train/{scene.name}/"
        assert {k: v for k, v in tree_hashes(out).items() if k.startswith(prefix)} == {
            k: v for k, v in reference.items() if k.startswith(prefix)
        }
    generate_split(out, "train", scenes=2, objects=(5, 6), seed=3, progress=False)
    assert tree_hashes(out) == reference


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("5-15", (5, 15)),
        ("10", (10, 10)),
        ("easy", (5, 5)),
        ("normal", (10, 10)),
        ("hard", (15, 15)),
        ("random", (5, 15)),
    ],
)
def test_object_ranges_and_presets(text, expected):
    assert parse_object_range(text, 30) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [("0", "at least 1"), ("9-5", "must not exceed"), ("40", "at most 30"), ("many", "expected N, A-B")],
)
def test_impossible_object_ranges(text, message):
    with pytest.raises(ClutterShapeError, match=message):
        parse_object_range(text, 30)


def test_written_files_get_ordinary_permissions(serial_run):
    mode = (serial_run / layout.DATASET_JSON).stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
