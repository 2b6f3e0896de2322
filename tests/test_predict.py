"""`predict` and the Python API (`Pipeline`) on a freshly simulated scene with the shipped
models, and Table III (box precision and recall) on hand-built boxes and on real output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clutter_shape.cli.main import main
from clutter_shape.dataset.records import InstanceGT
from clutter_shape.evaluation.box_pr import BOX_THRESHOLDS, match_counts, pairwise_box_iou, summary
from clutter_shape.geometry.transforms import make_transform, rotation_z
from clutter_shape.objects.deformation import Deformation


def box(x: float, y: float, turn: float = 0.0) -> np.ndarray:
    return make_transform(rotation_z(turn), np.array([x, y, 0.05]))


def test_pairwise_iou_is_one_for_the_same_box_zero_across_categories_and_symmetric_for_a_can():
    extent = np.array([0.1, 0.06, 0.04])
    truth = [
        InstanceGT(k, 1, name, "m", pose, size, Deformation(), (0.5, 0.5, 0.5), False)
        for k, (name, pose, size) in enumerate(
            [("box", box(0, 0), extent), ("can", box(0.5, 0), np.array([0.07, 0.07, 0.1]))]
        )
    ]
    iou = pairwise_box_iou(
        ["box", "box", "can"],
        [box(0, 0), box(0.5, 0), box(0.5, 0, turn=0.7)],
        [extent, extent, np.array([0.07, 0.07, 0.1])],
        truth,
    )
    assert iou[0, 0] == pytest.approx(1.0)
    assert iou[1, 1] == 0.0  # a box where a can stands does not match it
    assert iou[2, 1] == pytest.approx(1.0, abs=0.005)  # a can turned about its axis is the same can (turns sampled)


def test_matching_is_greedy_by_score_one_to_one_and_ignores_unseen_objects():
    iou = np.array([[0.9, 0.0, 0.0], [0.8, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.6]])
    scores = np.array([0.5, 0.9, 0.7, 0.8])
    counted = np.array([True, True, False])
    hit, counts = match_counts(iou, scores, counted, 0.25)
    # prediction 1 scores higher and takes object 0; prediction 0 is then a duplicate
    assert hit.tolist() == [False, True, True, False]
    assert counts.tolist() == [True, True, True, False]  # the one on the unseen object 2 counts for nothing
    hit, _ = match_counts(iou, scores, counted, 0.5)
    assert hit.tolist() == [False, True, False, False]


def test_perfect_predictions_score_100_and_a_duplicate_of_each_halves_precision():
    n = len(BOX_THRESHOLDS)
    perfect = summary(np.full(n, 10.0), np.full(n, 10.0), 10)
    assert perfect["mAP"] == perfect["mAR"] == perfect["F1"] == 100.0
    doubled = summary(np.full(n, 10.0), np.full(n, 20.0), 10)
    assert doubled["mAP"] == 50.0 and doubled["mAR"] == 100.0
    assert doubled["F1"] == pytest.approx(2 * 50 * 100 / 150)


@pytest.fixture(scope="module")
def predicted(ten_object_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`predict` on the held-out 10-object scene's split, the shipped models, every instance kept."""
    out = tmp_path_factory.mktemp("predict") / "pred"
    assert main(["predict", str(ten_object_dataset / "test"), "--out", str(out), "--min-score", "0", "--quiet"]) == 0
    return out


def test_predict_writes_the_spec_files_and_resumes(predicted: Path, ten_object_dataset: Path, capsys):
    scene = predicted / "000000"
    objects = json.loads((scene / "objects.json").read_text())
    assert objects["format"] == "clutter-shape-pred/1" and objects["method"]["pose"] == "estimated"
    assert objects["method"]["pipeline"] == "predict" and len(objects["method"]["pose_model"]["sha256"]) == 64
    assert len(objects["objects"]) >= 6
    for entry in objects["objects"]:
        assert (scene / entry["shape"]).is_file() and (scene / entry["mesh"]).is_file()
        assert np.asarray(entry["T_world_obj"]).shape == (4, 4)
    with np.load(scene / "segmentation.npz") as segmentation:
        assert len(segmentation["instance_category"]) == len(objects["objects"])
    assert (scene / "view_masks.npz").is_file()
    capsys.readouterr()
    assert main(["predict", str(ten_object_dataset / "test"), "--out", str(predicted), "--quiet"]) == 0
    assert "0 scene(s) predicted" in capsys.readouterr().out


def test_evaluate_prints_table_iii_for_predictions(predicted: Path, ten_object_dataset: Path, capsys, tmp_path):
    """With ground-truth segments and known poses every box of this scene is found at every
    threshold up to 0.55 (the shape model's extents are close to the truth's): 100; `predict`'s
    objects all count as predictions."""
    split = str(ten_object_dataset / "test")
    known = tmp_path / "known"
    assert main(["estimate", split, "--segmentation", "gt", "--pose", "known", "--out", str(known), "--quiet"]) == 0
    report = tmp_path / "eval.json"
    assert (
        main(["evaluate", split, "--pred", str(predicted), "--pred", str(known), "--json", str(report), "--quiet"]) == 0
    )
    assert "Table III" in capsys.readouterr().out
    boxes = json.loads(report.read_text())["boxes"]
    truth = boxes["known"]["test"]["overall"]
    assert truth["mAP"] == truth["mAR"] == truth["F1"] == 100.0
    ours = boxes["pred"]["test"]["overall"]
    written = json.loads((predicted / "000000" / "objects.json").read_text())["objects"]
    assert ours["predictions"] == len(written) and ours["ground_truth"] == truth["ground_truth"] >= 8
    assert 20.0 < ours["F1"] < 100.0  # one scene of the shipped models: issue 13's bar is for whole splits


def test_min_score_drops_the_low_scored_instances_and_lists_them(ten_object_scene: Path, tmp_path, predicted: Path):
    everything = json.loads((predicted / "000000" / "objects.json").read_text())
    scores = sorted(o["score"] for o in everything["objects"])
    cut = 0.5 * (scores[0] + scores[-1])
    out = tmp_path / "strict"
    assert main(["predict", str(ten_object_scene), "--out", str(out), "--min-score", f"{cut}", "--quiet"]) == 0
    kept = json.loads((out / "objects.json").read_text())
    assert all(o["score"] >= cut for o in kept["objects"])
    assert len(kept["objects"]) == sum(s >= cut for s in scores)
    dropped = [s for s in kept["skipped"] if "below min_score" in s["reason"]]
    assert len(dropped) == sum(s < cut for s in scores)


def test_the_python_api_returns_what_predict_writes(ten_object_scene: Path, predicted: Path, tmp_path):
    from clutter_shape import Pipeline, PipelineConfig

    prediction = Pipeline(PipelineConfig(min_score=0.0)).predict(ten_object_scene)
    written = json.loads((predicted / "000000" / "objects.json").read_text())["objects"]
    assert [o.category for o in prediction.objects] == [o["category"] for o in written]
    for obj, entry in zip(prediction.objects, written, strict=True):
        np.testing.assert_allclose(obj.T_world_obj, entry["T_world_obj"], atol=1e-9)
        assert len(obj.mesh.faces) > 0 and obj.mesh.vertices.shape == obj.mesh_vertices.shape
    assert set(prediction.seconds) == {"fuse", "segment", "shape"}
    path = prediction.save(tmp_path / "api")
    assert path.name == "objects.json" and "write" in prediction.seconds


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--min-score", "1.5"], "--min-score must lie in 0..1"),
        (["--pose", "known", "--pose-model", "x.pt"], "--pose-model applies to --pose estimated"),
        (["--method", "direct", "--pose", "known"], "--method direct regresses its own poses"),
        (["--direct-model", "x.pt"], "--direct-model applies to --method direct only"),
        (["--shape-model", "missing.pt"], "--shape-model: model file not found"),
    ],
)
def test_predict_refuses_impossible_options_in_one_line(ten_object_scene: Path, tmp_path, capsys, extra, message):
    assert main(["predict", str(ten_object_scene), "--out", str(tmp_path / "p"), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p").exists()


def test_predict_of_a_missing_scene_is_one_line(tmp_path, capsys):
    assert main(["predict", str(tmp_path / "nowhere"), "--out", str(tmp_path / "p")]) == 2
    assert "scene folder not found" in capsys.readouterr().err


def test_point_features_are_kept_for_one_loaded_scene_not_its_folder(ten_object_scene: Path):
    """A robot's capture folder is written again with new frames between calls: the fused
    segmenter keeps the last scene's point features for its refiner, and must not hand them to
    the next load of that folder, even when the new cloud has as many points."""
    from dataclasses import replace

    from clutter_shape.dataset.cloud import fuse_scene
    from clutter_shape.dataset.reader import load_scene
    from clutter_shape.segmentation.fused.predict import FusedSegmenter

    segmenter = FusedSegmenter()
    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=False)
    first = segmenter.point_outputs(scene, cloud)
    assert segmenter.point_outputs(scene) is first  # the same scene: computed once
    moved = replace(cloud, points=cloud.points + np.float32(0.02))  # new frames, as many points
    again = segmenter.point_outputs(load_scene(ten_object_scene), moved)
    assert len(again.embedding) == len(first.embedding)
    assert not np.array_equal(again.offsets, first.offsets)
    np.testing.assert_array_equal(again.offsets, segmenter.points.outputs(moved.points, moved.colors).offsets)
