"""The bad-input catalogue (docs/errors.md): every case one line on stderr naming the file or
option and the problem, exit status 2, no traceback, nothing half-written.

Each case damages a copy of a real simulated scene, of a real prediction of it or of a real
model file, and runs a real command on it in-process (``main``): an uncaught exception fails
the case with its traceback. ``test_every_command_on_every_damaged_scene`` then walks every
command that reads scenes over every damaged scene.
"""

from __future__ import annotations

import errno
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image

from clutter_shape.cli.main import main
from clutter_shape.dataset import layout
from clutter_shape.pose.model_io import SHIPPED_POSE_MODEL

DOCS = Path(__file__).resolve().parents[1] / "docs" / "errors.md"


@dataclass
class Work:
    """One case's folder: ``scene`` (a copy of the 10-object scene), ``pred`` (a copy of its
    prediction by ``predict --pose known``), ``out`` (where the command may write: it must
    not exist afterwards) and ``tmp`` for anything else."""

    scene: Path
    pred: Path
    out: Path
    tmp: Path


@dataclass(frozen=True)
class Case:
    id: str
    fragment: str
    """Part of the one-line message that names the problem."""
    run: Callable[[Work], list]
    """Damages the inputs and returns the command's arguments."""
    names: Callable[[Work], str] | None = None
    """The file or option the message must name (default: none checked beyond ``fragment``)."""


def predict(w: Work, *extra) -> list:
    return ["predict", w.scene, "--out", w.out, "--quiet", *extra]


def evaluate(w: Work) -> list:
    """evaluate of the scene's split with the (damaged) prediction as its only scene."""
    return ["evaluate", w.scene.parent, "--pred", w.pred.parent, "--json", w.out / "e.json", "--quiet"]


def estimate(w: Work, *extra) -> list:
    return ["estimate", w.scene, "--segmentation", w.pred, "--out", w.out, "--quiet", *extra]


def write_json(path: Path, data: object) -> None:
    path.write_text(json.dumps(data))


def edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    write_json(path, data)


def edit_npz(path: Path, edit: Callable[[dict], None]) -> None:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    edit(arrays)
    np.savez(path, **arrays)


def truncate(path: Path) -> None:
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def save_mesh(mesh: trimesh.Trimesh, path: Path) -> Path:
    mesh.export(path)
    return path


def library(w: Work, mesh: Path, category: str = "can") -> list:
    spec = w.tmp / "library.yaml"
    spec.write_text(yaml.safe_dump({"models": [{"name": "mine", "category": category, "mesh": str(mesh)}]}))
    return ["simulate", w.out, "--split", "test", "--scenes", "1", "--objects", "1", "--seed", "0", "--library", spec]


def damaged_depth(w: Work, image: np.ndarray) -> list:
    Image.fromarray(image).save(w.scene / "depth" / "000001.png")
    return predict(w)


def open_box() -> trimesh.Trimesh:
    box = trimesh.creation.box((0.06, 0.06, 0.1))
    return trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)  # one face missing: not watertight


def view_masks(w: Work, edit: Callable[[dict], None]) -> list:
    edit_npz(w.pred / "view_masks.npz", edit)
    return evaluate(w)


def under_a_file(w: Work) -> list:
    """--out below a plain file: the folder cannot be made."""
    (w.tmp / "file").write_text("x")
    return ["predict", w.scene, "--out", w.tmp / "file" / "pred", "--quiet"]


def fill_disk(w: Work, monkeypatch: pytest.MonkeyPatch) -> list:
    """The disk fills while segment writes its segmentation: every write into an atomically
    written file fails as a full disk's does, after the temporary file exists."""
    import clutter_shape.atomic_io as atomic_io

    class FullDisk:
        def __init__(self, handle):
            self.handle = handle

        def write(self, data: bytes) -> int:
            raise OSError(errno.ENOSPC, "No space left on device")

        def fileno(self) -> int:
            return self.handle.fileno()

        def __enter__(self):
            return self

        def __exit__(self, *exc) -> None:
            self.handle.close()

    real_fdopen = atomic_io.os.fdopen
    monkeypatch.setattr(atomic_io.os, "fdopen", lambda fd, mode: FullDisk(real_fdopen(fd, mode)))
    return ["segment", w.scene, "--method", "point", "--out", w.out]


CASES = [
    # The scene folder (every command that reads a scene; predict here).
    Case("scene-camera-missing", "missing file", lambda w: [(w.scene / layout.SCENE_CAMERA).unlink(), *predict(w)][1:]),
    Case(
        "scene-camera-corrupt",
        "corrupt JSON",
        lambda w: [(w.scene / layout.SCENE_CAMERA).write_text('{"0": {'), *predict(w)][1:],
        lambda w: layout.SCENE_CAMERA,
    ),
    Case(
        "scene-camera-wrong-types",
        "cam_K",
        lambda w: [edit_json(w.scene / layout.SCENE_CAMERA, lambda d: d["2"].update(cam_K="wide")), *predict(w)][1:],
    ),
    Case(
        "scene-camera-fewer-views",
        "view",
        lambda w: [edit_json(w.scene / layout.SCENE_CAMERA, lambda d: d.pop("4")), *predict(w)][1:],
    ),
    Case("rgb-missing", "missing file", lambda w: [(w.scene / "rgb" / "000002.png").unlink(), *predict(w)][1:]),
    Case("rgb-truncated", "corrupt image", lambda w: [truncate(w.scene / "rgb" / "000002.png"), *predict(w)][1:]),
    Case(
        "rgb-other-size",
        "is 320x240",
        lambda w: [Image.new("RGB", (320, 240)).save(w.scene / "rgb" / "000003.png"), *predict(w)][1:],
    ),
    Case("depth-missing", "missing file", lambda w: [(w.scene / "depth" / "000000.png").unlink(), *predict(w)][1:]),
    Case(
        "depth-not-an-image",
        "corrupt image",
        lambda w: [(w.scene / "depth" / "000001.png").write_bytes(b"\x89PNG junk"), *predict(w)][1:],
    ),
    Case("depth-other-size", "is 64x48", lambda w: damaged_depth(w, np.ones((48, 64), np.uint16))),
    Case("depth-three-channels", "one channel", lambda w: damaged_depth(w, np.zeros((480, 640, 3), np.uint8))),
    Case("depth-empty", "empty depth image", lambda w: damaged_depth(w, np.zeros((480, 640), np.uint16))),
    Case(
        "depth-absurd",
        "no measured depth falls on the workspace",
        lambda w: [
            edit_json(w.scene / layout.SCENE_CAMERA, lambda d: [v.update(depth_scale=100.0) for v in d.values()]),
            *predict(w),
        ][1:],
    ),
    Case(
        "scene-gt-corrupt",
        "corrupt JSON",
        lambda w: [(w.scene / layout.SCENE_GT).write_text("[1, 2"), *predict(w, "--pose", "known")][1:],
    ),
    Case(
        "scene-objects-unknown-category",
        "unknown category",
        lambda w: [
            edit_json(w.scene / "scene_objects.json", lambda d: d["instances"][0].update(category="teapot")),
            *predict(w, "--pose", "known"),
        ][1:],
    ),
    # Prediction folders (estimate and evaluate read them).
    Case(
        "segmentation-missing", "segmentation.npz", lambda w: [(w.pred / "segmentation.npz").unlink(), *estimate(w)][1:]
    ),
    Case(
        "segmentation-truncated", "corrupt archive", lambda w: [truncate(w.pred / "segmentation.npz"), *estimate(w)][1:]
    ),
    Case(
        "segmentation-of-another-scene",
        "the segmentation of another scene",
        lambda w: [
            edit_npz(w.pred / "segmentation.npz", lambda a: a.update(points=a["points"] + np.float32(0.3))),
            *estimate(w),
        ][1:],
    ),
    Case(
        "segmentation-category-out-of-range",
        "instance_category",
        lambda w: [
            edit_npz(w.pred / "segmentation.npz", lambda a: a["instance_category"].__setitem__(0, 99)),
            *estimate(w),
        ][1:],
    ),
    Case(
        "view-masks-fewer-views", "another scene", lambda w: view_masks(w, lambda a: a.update(labels=a["labels"][:4]))
    ),
    Case(
        "view-masks-other-size",
        "another scene",
        lambda w: view_masks(w, lambda a: a.update(labels=a["labels"][:, ::2, ::2])),
    ),
    Case(
        "view-masks-labels-without-masks",
        "mask index",
        lambda w: view_masks(
            w, lambda a: a.update(view=a["view"][:0], category=a["category"][:0], score=a["score"][:0])
        ),
    ),
    Case(
        "view-masks-category-out-of-range",
        "category is out of range",
        lambda w: view_masks(w, lambda a: a["category"].__setitem__(0, 40)),
    ),
    Case(
        "objects-json-corrupt", "corrupt JSON", lambda w: [(w.pred / "objects.json").write_text("{"), *evaluate(w)][1:]
    ),
    Case(
        "objects-json-unknown-category",
        "unknown category",
        lambda w: [
            edit_json(w.pred / "objects.json", lambda d: d["objects"][0].update(category="teapot")),
            *evaluate(w),
        ][1:],
    ),
    Case("shape-ply-missing", "missing file", lambda w: [(w.pred / "shapes" / "0.ply").unlink(), *evaluate(w)][1:]),
    Case(
        "shape-ply-corrupt",
        "0.ply",
        lambda w: [(w.pred / "shapes" / "0.ply").write_bytes(b"ply\nformat ascii"), *evaluate(w)][1:],
    ),
    Case(
        "prediction-of-another-scene",
        "another scene",
        lambda w: [edit_json(w.pred / "objects.json", lambda d: d.update(scene="999999")), *evaluate(w)][1:],
    ),
    # Model files.
    Case("model-missing", "model file not found", lambda w: predict(w, "--shape-model", w.tmp / "none.pt")),
    Case(
        "model-truncated",
        "cannot read",
        lambda w: [
            shutil.copy(SHIPPED_POSE_MODEL, w.tmp / "m.pt"),
            truncate(w.tmp / "m.pt"),
            *predict(w, "--pose-model", w.tmp / "m.pt"),
        ][2:],
    ),
    Case("model-of-another-kind", "is not a", lambda w: predict(w, "--shape-model", SHIPPED_POSE_MODEL)),
    # Meshes of a user's library (simulate --library).
    Case(
        "library-unknown-category",
        "unknown category",
        lambda w: library(w, save_mesh(trimesh.creation.box((0.05,) * 3), w.tmp / "b.stl"), "teapot"),
    ),
    Case("library-mesh-missing", "mesh file not found", lambda w: library(w, w.tmp / "gone.stl")),
    Case(
        "library-mesh-corrupt",
        "b.stl",
        lambda w: [(w.tmp / "b.stl").write_bytes(b"solid junk\n"), *library(w, w.tmp / "b.stl")][1:],
    ),
    Case(
        "library-mesh-in-millimetres",
        "millimetres",
        lambda w: library(w, save_mesh(trimesh.creation.cylinder(33.0, 120.0), w.tmp / "mm.stl")),
    ),
    # Options.
    Case("option-impossible-score", "--min-score must lie in 0..1", lambda w: predict(w, "--min-score", "1.5")),
    Case("option-no-cuda", "no CUDA device", lambda w: predict(w, "--device", "cuda:0")),
    Case("option-names-per-pred", "one --name per --pred", lambda w: [*evaluate(w), "--name", "a", "--name", "b"]),
    Case(
        "option-out-is-the-segmentation",
        "is the segmentation folder it reads",
        lambda w: ["estimate", w.scene.parent, "--segmentation", w.pred.parent, "--out", w.pred.parent, "--quiet"],
    ),
    # Outputs.
    Case("output-under-a-file", "Not a directory", lambda w: under_a_file(w)),
]


@pytest.fixture(scope="module")
def known_prediction(ten_object_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("known") / ten_object_scene.name
    assert main(["predict", str(ten_object_scene), "--out", str(out), "--pose", "known", "--quiet"]) == 0
    return out


def work_of(tmp_path: Path, ten_object_scene: Path, known_prediction: Path) -> Work:
    scene = tmp_path / "data" / "test" / ten_object_scene.name
    shutil.copytree(ten_object_scene, scene)
    shutil.copy(ten_object_scene.parents[1] / layout.DATASET_JSON, scene.parents[1] / layout.DATASET_JSON)
    pred = tmp_path / "pred" / "test" / ten_object_scene.name
    shutil.copytree(known_prediction, pred)
    (tmp_path / "scratch").mkdir()
    return Work(scene, pred, tmp_path / "out", tmp_path / "scratch")


def assert_refused(argv: list, capsys: pytest.CaptureFixture, fragment: str, out: Path) -> str:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (code, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert ": error: " in lines[0] and fragment in lines[0], lines[0]
    assert not out.exists() or not any(p.is_file() for p in out.rglob("*")), sorted(out.rglob("*"))
    return lines[0]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_line_and_exit_2(case: Case, tmp_path, capsys, ten_object_scene, known_prediction):
    work = work_of(tmp_path, ten_object_scene, known_prediction)
    line = assert_refused(case.run(work), capsys, case.fragment, work.out)
    assert str(tmp_path) in line or "--" in line or "/clutter_shape/" in line, "names no file or option"
    if case.names is not None:
        assert case.names(work) in line


def test_a_full_disk_is_one_line_and_leaves_no_half_file(
    tmp_path, capsys, ten_object_scene, known_prediction, monkeypatch
):
    work = work_of(tmp_path, ten_object_scene, known_prediction)
    line = assert_refused(fill_disk(work, monkeypatch), capsys, "No space left on device", work.out)
    assert str(work.out / "segmentation.npz") in line
    assert not list(tmp_path.rglob("*.tmp"))


def test_an_open_mesh_is_simulated_as_the_scans_are(tmp_path, capsys, ten_object_scene, known_prediction):
    """Not an error: 13 of the 35 YCB scans are not watertight either. Collisions use the
    mesh's convex decomposition and the truth samples its surface, neither needs it closed."""
    work = work_of(tmp_path, ten_object_scene, known_prediction)
    assert main([str(a) for a in library(work, save_mesh(open_box(), work.tmp / "open.ply"))]) == 0
    assert (work.out / "test" / "000000" / "scene_objects.json").is_file()


def test_a_scene_of_bare_table_predicts_no_objects(tmp_path, capsys, ten_object_scene, known_prediction):
    """An empty bin is an answer, not an error: every view sees the bare table, and predict
    writes objects.json with no objects and exits 0."""
    from clutter_shape.dataset.reader import load_scene

    work = work_of(tmp_path, ten_object_scene, known_prediction)
    for view in load_scene(work.scene).views:
        camera = view.camera
        normal = camera.R_w2c[:, 2]  # the world's z axis in the camera frame: the table's normal
        with np.errstate(divide="ignore"):
            depth = (normal @ camera.t_w2c) / (camera.pixel_rays() @ normal)  # along each ray to z = 0
        raw = np.where(np.isfinite(depth) & (depth > 0), depth * 1000.0 / view.depth_scale, 0)
        Image.fromarray(np.round(raw).astype(np.uint16)).save(work.scene / "depth" / f"{view.view_id:06d}.png")
    assert main([str(a) for a in predict(work)]) == 0
    written = json.loads((work.out / "objects.json").read_text())
    assert written["objects"] == [] and written["scene"] == work.scene.name


SCENE_CASES = [c for c in CASES if c.id.startswith(("scene-", "rgb-", "depth-"))]
"""The cases that damage the scene folder (each shown above through predict)."""


def every_command(w: Work) -> dict[str, list]:
    """Every command that reads a scene, on the case's scene."""
    return {
        "preview": ["preview", w.scene, "--out", w.out / "p.png"],
        "segment": ["segment", w.scene, "--method", "point", "--out", w.out / "seg"],
        "estimate": ["estimate", w.scene, "--segmentation", "gt", "--out", w.out / "est", "--quiet"],
        "predict": ["predict", w.scene, "--out", w.out / "pred", "--quiet"],
        "evaluate": evaluate(w),
        "demo": ["demo", w.scene, "--out", w.out / "demo", "--quiet"],
    }


@pytest.mark.parametrize("case", SCENE_CASES, ids=[c.id for c in SCENE_CASES])
def test_every_command_on_every_damaged_scene(case: Case, tmp_path, capsys, ten_object_scene, known_prediction):
    """No command lets a damaged scene through as a traceback: each one either works (the
    damage does not concern it: preview needs no scene_gt.json) or refuses in one line."""
    work = work_of(tmp_path, ten_object_scene, known_prediction)
    case.run(work)  # damage the scene once; the returned predict command is not run here
    for name, argv in every_command(work).items():
        code = main([str(a) for a in argv])
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip() and "%|" not in line]
        assert code in (0, 2), (name, code)
        if code == 2:
            assert len(err) == 1 and ": error: " in err[0], (name, err)


def test_the_catalogue_lists_every_case():
    text = DOCS.read_text()
    missing = [c.id for c in CASES if f"`{c.id}`" not in text]
    assert not missing and len(CASES) >= 30, missing
