"""evaluate(): rectangle-metric scoring, splits, k-fold means and figures.

The checkpoints here are "oracles": a tiny model whose last head layer is zeroed and whose
bias encodes one known rectangle, so every image gets the same, known prediction and the
expected verdicts follow from the labels alone.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.evaluation.evaluate import evaluate, score_scene, write_report
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.checkpoint_io import save_checkpoint
from fvitgrasp.models.encoding import encode_targets, input_affine
from fvitgrasp.models.registry import create_model

pytestmark = pytest.mark.usefixtures("one_torch_thread")

IMG, CROP = 64, 240


def oracle_checkpoint(path, rect_scene: GraspRects, split: dict | None = None, head="rect_cossin"):
    """A checkpoint that predicts ``rect_scene`` (pixels of a 640x480 scene) for every image."""
    A = input_affine((640, 480), IMG, CROP)
    target = encode_targets(rect_scene.transformed(A), head, (IMG, IMG))[0]
    model = create_model("fvit_grasp_tiny", head_type=head, img_size=IMG)
    last = model.head.mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.as_tensor(target))
    meta = {"head_type": head, "img_size": IMG, "crop_size": CROP}
    if split is not None:
        meta["split"] = split
    return save_checkpoint(path, model, meta)


@pytest.fixture(scope="module")
def sample(cornell_sample_dir):
    return CornellDataset(cornell_sample_dir)


def test_score_scene():
    gt = GraspRects([[100, 100, 0.0, 40, 20], [300, 300, 1.0, 40, 20]])
    hit = score_scene(GraspRects([101, 100, 0.1, 40, 20]), gt)
    assert hit["success"] and hit["best_iou"] > 0.8 and hit["angle_diff_deg"] == pytest.approx(np.degrees(0.1))
    turned = score_scene(GraspRects([100, 100, 0.7, 40, 20]), gt)  # 40 deg off the overlapping one
    assert not turned["success"] and turned["angle_diff_deg_at_best_iou"] == pytest.approx(np.degrees(0.7))


def test_oracle_on_all_scenes(sample, cornell_sample_dir, tmp_path):
    target = sample[0].positives[[0]]
    ckpt = oracle_checkpoint(tmp_path / "oracle.safetensors", target)
    report = evaluate(ckpt, cornell_sample_dir, split="all", progress=False, figures_dir=tmp_path / "fig")
    assert report["split"] == "all" and report["n_images"] == len(sample)
    by_id = {r["scene_id"]: r for r in report["images"]}
    first = by_id[sample[0].scene_id]
    assert first["success"] and first["best_iou"] > 0.99 and first["angle_diff_deg"] < 0.1
    np.testing.assert_allclose(first["predicted"], target.array[0], atol=1e-3)
    # every verdict agrees with scoring the known prediction directly
    for scene in sample:
        assert by_id[scene.scene_id]["success"] == score_scene(target, scene.positives)["success"]
    assert report["accuracy"] == pytest.approx(np.mean([r["success"] for r in report["images"]]))
    names = sorted(p.split("/")[-1] for p in report["figures"])
    assert "successes.png" in names
    grid = Image.open(report["figures"][0])
    assert grid.size[0] >= 256
    out = write_report(report, tmp_path / "r" / "report.json")
    assert json.loads(out.read_text())["n_images"] == len(sample)


def test_recorded_split_is_the_default(sample, cornell_sample_dir, tmp_path):
    split = {"mode": "image", "fold": 3, "folds": 5, "seed": 0, "dataset_size": len(sample)}
    ckpt = oracle_checkpoint(tmp_path / "m.safetensors", sample[0].positives[[0]], split)
    report = evaluate(ckpt, cornell_sample_dir, progress=False)
    assert report["split"] == "image" and report["n_images"] == 2
    assert report["folds"][0]["fold"] == 3
    other = evaluate(ckpt, cornell_sample_dir, split="image", fold=1, progress=False)
    assert {r["scene_id"] for r in other["images"]}.isdisjoint({r["scene_id"] for r in report["images"]})
    trained_on = evaluate(ckpt, cornell_sample_dir, split="train", progress=False)
    assert trained_on["split"] == "train" and trained_on["n_images"] == 8
    assert {r["scene_id"] for r in trained_on["images"]}.isdisjoint({r["scene_id"] for r in report["images"]})
    with pytest.warns(UserWarning, match="object-wise"):
        mixed = evaluate(ckpt, cornell_sample_dir, split="object", progress=False)
    assert mixed["warnings"]


def test_kfold_mean_over_fold_checkpoints(sample, cornell_sample_dir, tmp_path):
    for k in range(5):
        split = {"mode": "image", "fold": k, "folds": 5, "seed": 0}
        # each fold's oracle predicts the first positive of a different scene
        oracle_checkpoint(tmp_path / f"fold{k}" / "best.safetensors", sample[2 * k].positives[[0]], split)
    report = evaluate(tmp_path, cornell_sample_dir, split="kfold", progress=False)
    assert report["split"] == "kfold" and len(report["folds"]) == 5
    assert report["n_images"] == len(sample)
    assert sorted(r["scene_id"] for r in report["images"]) == sample.scene_ids  # each scene once
    accs = [f["accuracy"] for f in report["folds"]]
    assert report["accuracy"] == pytest.approx(np.mean(accs))
    assert report["accuracy_std"] == pytest.approx(np.std(accs))


def test_kfold_rejects_duplicate_folds_and_empty_folders(sample, cornell_sample_dir, tmp_path):
    split = {"mode": "image", "fold": 0, "folds": 5, "seed": 0}
    a = oracle_checkpoint(tmp_path / "a.safetensors", sample[0].positives[[0]], split)
    b = oracle_checkpoint(tmp_path / "b.safetensors", sample[0].positives[[0]], split)
    with pytest.raises(ValueError, match="two checkpoints for fold 0"):
        evaluate([a, b], cornell_sample_dir, split="kfold", progress=False)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        evaluate(tmp_path / "missing.safetensors", cornell_sample_dir, split="kfold", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"fold\*"):
        evaluate(tmp_path / "empty", cornell_sample_dir, split="kfold", progress=False)


def test_checkpoint_without_split_needs_a_fold(sample, cornell_sample_dir, tmp_path):
    ckpt = oracle_checkpoint(tmp_path / "m.safetensors", sample[0].positives[[0]])
    with pytest.raises(ValueError, match="fold"):
        evaluate(ckpt, cornell_sample_dir, split="image", progress=False)
    report = evaluate(ckpt, cornell_sample_dir, split="image", fold=0, progress=False)
    assert report["n_images"] == 2


def test_bad_batch_size_and_folder_without_kfold_are_clear(cornell_sample_dir, tmp_path):
    ckpt = oracle_checkpoint(tmp_path / "fold0" / "best.safetensors", GraspRects([320, 240, 0, 40, 20]),
                             {"mode": "image", "fold": 0, "folds": 5, "seed": 0})
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1, found 0"):
        evaluate(ckpt, cornell_sample_dir, batch_size=0, progress=False)
    with pytest.raises(ValueError, match="n_figures"):
        evaluate(ckpt, cornell_sample_dir, n_figures=-1, progress=False)
    oracle_checkpoint(tmp_path / "fold1" / "best.safetensors", GraspRects([320, 240, 0, 40, 20]),
                      {"mode": "image", "fold": 1, "folds": 5, "seed": 0})
    with pytest.raises(ValueError, match="folder holds 2.*--split kfold"):
        evaluate(tmp_path, cornell_sample_dir, progress=False)


def test_a_held_out_fold_that_differs_from_the_recorded_one_is_flagged(sample, cornell_sample_dir, tmp_path):
    split = {"mode": "object", "fold": 0, "folds": 5, "seed": 0, "dataset_size": len(sample),
             "object_ids": str(tmp_path / "gone.txt"),
             "test_scene_ids": [sample[0].scene_id, sample[9].scene_id]}  # not a contiguous block
    ckpt = oracle_checkpoint(tmp_path / "m.safetensors", sample[0].positives[[0]], split)
    with pytest.warns(UserWarning):
        report = evaluate(ckpt, cornell_sample_dir, progress=False)
    text = " ".join(report["warnings"])
    assert "gone.txt" in text and "is not there" in text
    assert "not the one recorded at training" in text and "2 scenes, 2 differ" in text  # {0, 1} vs {0, 9}
    # the recorded fold reproduced: no warning
    recorded = {**split, "object_ids": None, "test_scene_ids": [sample[0].scene_id, sample[1].scene_id]}
    ok = oracle_checkpoint(tmp_path / "ok.safetensors", sample[0].positives[[0]], recorded)
    assert not evaluate(ok, cornell_sample_dir, progress=False)["warnings"]


def test_kfold_with_one_checkpoint_is_refused(sample, cornell_sample_dir, tmp_path):
    a = oracle_checkpoint(tmp_path / "a.safetensors", sample[0].positives[[0]],
                          {"mode": "image", "fold": 0, "folds": 5, "seed": 0})
    with pytest.raises(ValueError, match="averages one checkpoint per fold, but found 1"):
        evaluate(a, cornell_sample_dir, split="kfold", progress=False)


def test_bf16_evaluation_scores_the_oracle_alike_and_says_its_dtype(sample, cornell_sample_dir, tmp_path):
    target = sample[0].positives[[0]]
    ckpt = oracle_checkpoint(tmp_path / "oracle.safetensors", target)
    fp32 = evaluate(ckpt, cornell_sample_dir, split="all", progress=False)
    bf16 = evaluate(ckpt, cornell_sample_dir, split="all", progress=False, dtype="bf16")
    assert (fp32["dtype"], bf16["dtype"]) == ("fp32", "bf16")
    assert [r["success"] for r in bf16["images"]] == [r["success"] for r in fp32["images"]]
    # the bias is the whole answer; bf16 rounds it (8 significant bits), within a few pixels
    np.testing.assert_allclose(bf16["images"][0]["predicted"], target.array[0], atol=3.0, rtol=0.02)


def test_a_refiner_scores_its_own_rectangle_and_a_refiner_trained_here_is_flagged(sample, cornell_sample_dir,
                                                                                  tmp_path):
    # the first stage answers a rectangle far from every label; the zoom model moves it back
    # onto scene 0's first positive (it answers "the crop's centre + offset", and the offset
    # is that from the first stage's centre to the label)
    label = sample[0].positives[[0]]
    cx, cy, theta, w, h = label.array[0]
    first = oracle_checkpoint(tmp_path / "first.safetensors", GraspRects([cx + 40, cy - 30, theta, w, h]))
    zoom_crop = 128
    A = input_affine((640, 480), IMG, zoom_crop, centre=(cx + 40, cy - 30))
    target = encode_targets(label.transformed(A), "rect_cossin", (IMG, IMG))[0]
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=IMG)
    with torch.no_grad():
        model.head.mlp[-1].weight.zero_()
        model.head.mlp[-1].bias.copy_(torch.as_tensor(target))
    meta = {"head_type": "rect_cossin", "img_size": IMG, "crop_size": zoom_crop, "crop_centre": "grasp"}
    zoom = save_checkpoint(tmp_path / "zoom.safetensors", model, meta)
    alone = evaluate(first, cornell_sample_dir, split="all", progress=False)
    refined = evaluate(first, cornell_sample_dir, split="all", refiner=zoom, progress=False,
                       figures_dir=tmp_path / "fig")
    assert Image.open(refined["figures"][0]).size[0] >= 256  # the refiner's squares, drawn
    by_id = {r["scene_id"]: r for r in refined["images"]}
    assert not {r["scene_id"]: r for r in alone["images"]}[sample[0].scene_id]["success"]
    assert by_id[sample[0].scene_id]["success"] and by_id[sample[0].scene_id]["best_iou"] > 0.99
    assert alone["refiner"] is None and refined["refiner"] == str(zoom)
    assert not refined["warnings"]
    trained_here = save_checkpoint(tmp_path / "zoom_here.safetensors", model, {
        **meta, "train_config": {"dataset": str(cornell_sample_dir)}, "split": {"test_scene_ids": []}})
    flagged = evaluate(first, cornell_sample_dir, split="all", refiner=trained_here, progress=False)
    assert any("was trained on" in w for w in flagged["warnings"])
