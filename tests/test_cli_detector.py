"""End to end through the console script: train two steps, then evaluate and predict
with the checkpoint that run wrote (LeRobot-style smoke test)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from fvitgrasp.cli.main import main


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def trained_run(cornell_sample_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # module-scoped: set up before the per-test fixture
    try:
        rc = main([
            "train", "--dataset", str(cornell_sample_dir), "--model", "fvit_grasp_tiny",
            "--head", "rect_cossin", "--img-size", "64", "--crop-size", "240",
            "--max-steps", "2", "--batch-size", "4", "--num-workers", "0",
            "--out", str(out), "--seed", "1", "--no-progress",
        ])
    finally:
        torch.set_num_threads(before)
    assert rc == 0
    return out


def test_train_writes_checkpoints_logs_and_resume_state(trained_run):
    for name in ("best", "last"):
        assert (trained_run / f"{name}.safetensors").is_file()
        meta = json.loads((trained_run / f"{name}.json").read_text())["metadata"]
        assert meta["head_type"] == "rect_cossin" and meta["img_size"] == 64
        assert meta["split"]["mode"] == "image" and meta["split"]["fold"] == 0
        assert len(meta["split"]["test_scene_ids"]) == 2  # 10 scenes, 5 folds
    assert json.loads((trained_run / "last.json").read_text())["metadata"]["global_step"] == 2
    assert (trained_run / "lightning" / "last.ckpt").is_file()
    metrics = list(trained_run.glob("logs/version_*/metrics.csv"))
    assert metrics and "train/loss" in metrics[0].read_text()


def test_evaluate_the_written_checkpoint(trained_run, cornell_sample_dir, tmp_path, capsys):
    report_path, figures = tmp_path / "report.json", tmp_path / "fig"
    rc = main([
        "evaluate", str(trained_run / "best.safetensors"), "--dataset", str(cornell_sample_dir),
        "--split", "image", "--out", str(report_path), "--figures", str(figures), "--no-progress",
    ])
    assert rc == 0
    assert "accuracy" in capsys.readouterr().out
    report = json.loads(report_path.read_text())
    assert report["split"] == "image" and report["n_images"] == 2
    meta = json.loads((trained_run / "best.json").read_text())["metadata"]
    assert sorted(r["scene_id"] for r in report["images"]) == sorted(meta["split"]["test_scene_ids"])
    assert 0.0 <= report["accuracy"] <= 1.0
    assert report["accuracy"] == pytest.approx(np.mean([r["success"] for r in report["images"]]))
    for r in report["images"]:
        assert len(r["predicted"]) == 5 and 0.0 <= r["best_iou"] <= 1.0
        assert 0.0 <= r["angle_diff_deg"] <= 90.0
    assert report["figures"] and all(Image.open(p).size[0] > 0 for p in report["figures"])


def test_predict_with_the_written_checkpoint(trained_run, cornell_sample_dir, tmp_path, capsys):
    out_png = tmp_path / "x.png"
    image = cornell_sample_dir / "pcd0100r.png"
    rc = main(["predict", str(trained_run / "last.safetensors"), str(image), "--out", str(out_png), "--json"])
    assert rc == 0
    printed = capsys.readouterr().out.splitlines()
    rect = json.loads(printed[0])
    assert set(rect) == {"cx", "cy", "theta", "w", "h"}
    drawn = np.asarray(Image.open(out_png))
    original = np.asarray(Image.open(image).convert("RGB"))
    assert drawn.shape == original.shape and (drawn != original).any()


def test_predict_bad_image_is_one_line_error(trained_run, tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    rc = main(["predict", str(trained_run / "last.safetensors"), str(bad)])
    assert rc == 1
    assert "not a readable image" in capsys.readouterr().err
    rc = main(["predict", str(trained_run / "last.safetensors"), str(tmp_path / "missing.png")])
    assert rc == 1


def test_train_bad_arguments_are_user_errors(cornell_sample_dir, tmp_path, capsys):
    rc = main(["train", "--dataset", str(cornell_sample_dir), "--out", str(tmp_path),
               "--img-size", "65", "--max-steps", "1"])
    assert rc == 1
    assert "multiple of 32" in capsys.readouterr().err
    rc = main(["train", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path), "--max-steps", "1"])
    assert rc == 1


def test_train_all_folds_then_kfold_evaluate(cornell_sample_dir, tmp_path, capsys):
    out = tmp_path / "kfold"
    rc = main([
        "train", "--dataset", str(cornell_sample_dir), "--model", "fvit_grasp_tiny",
        "--img-size", "64", "--crop-size", "240", "--max-steps", "1", "--batch-size", "8",
        "--num-workers", "0", "--fold", "all", "--folds", "2", "--out", str(out), "--no-progress",
    ])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["fold0", "fold1"]
    report_path = tmp_path / "kfold.json"
    rc = main(["evaluate", str(out), "--dataset", str(cornell_sample_dir), "--split", "kfold",
               "--out", str(report_path), "--no-progress"])
    assert rc == 0
    assert "over 2 folds" in capsys.readouterr().out
    report = json.loads(report_path.read_text())
    assert [f["fold"] for f in report["folds"]] == [0, 1]
    assert report["n_images"] == 10
    assert report["accuracy"] == pytest.approx(np.mean([f["accuracy"] for f in report["folds"]]))


def test_a_zoom_run_refines_through_the_console_script(trained_run, cornell_sample_dir, tmp_path, capsys):
    zoom = tmp_path / "zoom"
    rc = main([
        "train", "--dataset", str(cornell_sample_dir), "--model", "fvit_grasp_tiny",
        "--head", "rect_cossin", "--img-size", "64", "--crop-size", "128", "--crop-centre", "grasp",
        "--max-translation", "16", "--max-steps", "2", "--batch-size", "4", "--num-workers", "0",
        "--out", str(zoom), "--seed", "1", "--no-progress",
    ])
    assert rc == 0
    assert json.loads((zoom / "last.json").read_text())["metadata"]["crop_centre"] == "grasp"
    first, image = str(trained_run / "last.safetensors"), str(cornell_sample_dir / "pcd0100r.png")
    capsys.readouterr()
    assert main(["predict", first, image, "--json", "--refiner", str(zoom / "last.safetensors")]) == 0
    refined = json.loads(capsys.readouterr().out.splitlines()[0])
    assert main(["predict", first, image, "--json", "--refiner", "none"]) == 0
    alone = json.loads(capsys.readouterr().out.splitlines()[0])
    assert refined != alone
    report = tmp_path / "r.json"
    assert main(["evaluate", first, "--dataset", str(cornell_sample_dir), "--split", "image",
                 "--refiner", str(zoom / "last.safetensors"), "--out", str(report), "--no-progress"]) == 0
    assert json.loads(report.read_text())["refiner"] == str(zoom / "last.safetensors")
    # the zoom model alone, or a first stage as a refiner: one line saying what to do
    assert main(["predict", str(zoom / "last.safetensors"), image]) == 1
    assert "--refiner ZOOM" in capsys.readouterr().err
    assert main(["predict", first, image, "--refiner", first]) == 1
    assert "not a zoom checkpoint" in capsys.readouterr().err
