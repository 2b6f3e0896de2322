"""The command line: working commands, and one-line errors (exit 2, nothing half-written)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from clutter_shape.cli.main import main
from clutter_shape.dataset import layout


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(code: int, err: str, fragment: str) -> None:
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "error" in lines[0] and fragment in lines[0], lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("objects", "fragment"),
    [("0", "at least 1 object"), ("9-5", "must not exceed"), ("100", "at most 30 objects fit"), ("lots", "expected N")],
)
def test_simulate_rejects_impossible_object_counts(capsys, tmp_path, objects, fragment):
    out = tmp_path / "data"
    code, _, err = run_cli(
        capsys, "simulate", out, "--split", "train", "--scenes", "1", "--objects", objects, "--seed", "0"
    )
    assert_one_line_error(code, err, fragment)
    assert not out.exists()


def test_simulate_rejects_bad_counts_and_libraries(capsys, tmp_path):
    out = tmp_path / "data"
    base = ["simulate", out, "--split", "train", "--objects", "5", "--seed", "0"]
    assert_one_line_error(*run_cli(capsys, *base, "--scenes", "0")[::2], "--scenes")
    assert_one_line_error(*run_cli(capsys, *base, "--scenes", "1", "--workers", "0")[::2], "--workers")
    library = tmp_path / "lib.yaml"
    library.write_text(yaml.safe_dump({"models": [{"name": "t", "category": "teapot", "mesh": "t.stl"}]}))
    assert_one_line_error(*run_cli(capsys, *base, "--scenes", "1", "--library", library)[::2], "unknown category")
    library.write_text(yaml.safe_dump({"models": [{"name": "c", "category": "can", "mesh": "gone.stl"}]}))
    assert_one_line_error(*run_cli(capsys, *base, "--scenes", "1", "--library", library)[::2], "mesh file not found")
    assert_one_line_error(*run_cli(capsys, *base, "--scenes", "1", "--library", tmp_path / "no.yaml")[::2], "not found")
    assert not out.exists()


def test_argument_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["simulate", "out", "--split", "x"])
    assert exit_info.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.fixture()
def scene_copy(ten_object_scene, tmp_path) -> Path:
    copy = tmp_path / "000000"
    shutil.copytree(ten_object_scene, copy)
    return copy


def test_preview_writes_a_picture(capsys, scene_copy, tmp_path):
    out = tmp_path / "pictures" / "preview.png"
    code, stdout, _ = run_cli(capsys, "preview", scene_copy, "--out", out, "--tile-width", "200")
    assert code == 0 and "fused cloud" in stdout
    with Image.open(out) as image:
        assert image.size == (600, 300)
        pixels = np.asarray(image)
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 500


@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        (lambda s: (s / "depth" / "000002.png").unlink(), "missing file"),
        (lambda s: (s / "depth" / "000002.png").write_bytes(b"not a png"), "corrupt image"),
        (lambda s: (s / layout.SCENE_CAMERA).write_text("{broken"), "corrupt JSON"),
        (
            lambda s: Image.fromarray(np.zeros((480, 640), np.uint16)).save(s / "depth" / "000001.png"),
            "empty depth image",
        ),
        (lambda s: Image.fromarray(np.ones((48, 64), np.uint16)).save(s / "depth" / "000001.png"), "is 64x48"),
    ],
)
def test_preview_names_the_broken_file(capsys, scene_copy, tmp_path, damage, fragment):
    damage(scene_copy)
    out = tmp_path / "preview.png"
    code, _, err = run_cli(capsys, "preview", scene_copy, "--out", out)
    assert_one_line_error(code, err, fragment)
    assert not out.exists()


def test_library_lists_the_builtin_models(capsys):
    code, out, _ = run_cli(capsys, "library")
    assert code == 0
    assert "025_mug" in out and "cup" in out and "both" in out


def test_console_script_keeps_stdout_and_stderr_clean(tmp_path):
    """PyBullet's banner and V-HACD's progress stay off the terminal."""
    result = subprocess.run(
        [sys.executable, "-m", "clutter_shape.cli.main", "simulate", tmp_path / "d", "--split", "s", "--scenes", "1",
         "--objects", "0", "--seed", "0"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.strip().splitlines() == [
        "clutter-shape simulate: error: --objects 0: a scene needs at least 1 object"
    ]


def test_unwritable_outputs_are_one_line_errors(capsys, scene_copy, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    args = ["simulate", blocker / "data", "--split", "s", "--scenes", "1", "--objects", "5", "--seed", "0"]
    assert_one_line_error(*run_cli(capsys, *args)[::2], str(blocker))
    assert_one_line_error(*run_cli(capsys, "preview", scene_copy, "--out", blocker / "p.png")[::2], str(blocker))
    folder = tmp_path / "folder.png"
    folder.mkdir()
    assert_one_line_error(*run_cli(capsys, "preview", scene_copy, "--out", folder)[::2], "is a folder")
    assert list(tmp_path.glob("*.tmp")) == [] and list(tmp_path.glob(".*.tmp")) == []


def test_too_many_workers(capsys, tmp_path):
    import os

    args = ["simulate", tmp_path / "d", "--split", "s", "--scenes", "1", "--objects", "5", "--seed", "0"]
    code, _, err = run_cli(capsys, *args, "--workers", str((os.cpu_count() or 1) + 1))
    assert_one_line_error(code, err, "CPUs")


def test_train_rejects_a_missing_or_misplaced_tuning_set(capsys, tiny_dataset, tmp_path):
    base = ["train", "segmentation", tiny_dataset, "--out", tmp_path / "m.pt", "--quiet"]
    assert_one_line_error(*run_cli(capsys, *base, "--tune-also", tmp_path / "none")[::2], "dataset folder not found")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(*run_cli(capsys, *base, "--tune-also", empty)[::2], "val")
    shape = ["train", "shape", tiny_dataset, "--out", tmp_path / "s.pt", "--tune-also", tiny_dataset]
    assert_one_line_error(*run_cli(capsys, *shape)[::2], "segmentation only")
    assert not (tmp_path / "m.pt").exists() and not (tmp_path / "s.pt").exists()


def test_no_compile_is_for_the_point_training_only(capsys, tiny_dataset, tmp_path):
    for task in (["segmentation", "--method", "rgb"], ["shape"]):
        args = ["train", *task, tiny_dataset, "--out", tmp_path / "m.pt", "--no-compile", "--quiet"]
        assert_one_line_error(*run_cli(capsys, *args)[::2], "--no-compile applies to segmentation with --method point")
    assert not (tmp_path / "m.pt").exists()
