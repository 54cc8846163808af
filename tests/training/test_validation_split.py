"""Model selection never looks at the test fold: the validation part is carved out of the
training folds, and evaluate() flags checkpoints that were selected on their test fold."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.training.config import TrainConfig
from fvitgrasp.training.data import split_indices, validation_split
from fvitgrasp.training.trainer import train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def sample(cornell_sample_dir):
    return CornellDataset(cornell_sample_dir)


@pytest.mark.parametrize("mode", ["image", "object"])
def test_validation_part_is_inside_the_training_folds(sample, mode):
    train_idx, test_idx = split_indices(sample, mode, fold=1, folds=5, seed=3)
    fit, val = validation_split(sample, train_idx, mode, 0.25, seed=3)
    assert len(val) == 2 and len(fit) == len(train_idx) - 2  # round(8 * 0.25)
    assert not set(val) & set(test_idx) and not set(val) & set(fit)
    assert sorted(np.concatenate([fit, val])) == sorted(train_idx)
    again = validation_split(sample, train_idx, mode, 0.25, seed=3)
    assert np.array_equal(again[1], val)  # seeded


def test_object_mode_keeps_objects_whole(tmp_path, sample):
    table = tmp_path / "z.txt"
    # 10 scenes, objects of 2 scenes each: a0 a0 a1 a1 ...
    table.write_text("".join(f"{sid} obj{k // 2}\n" for k, sid in enumerate(sample.scene_ids)))
    ds = CornellDataset(sample.root, object_ids_path=table)
    train_idx, _ = split_indices(ds, "object", fold=0, folds=5, seed=0)
    fit, val = validation_split(ds, train_idx, "object", 0.25, seed=1)
    ids = ds.object_ids
    assert len(val) and not set(ids[fit]) & set(ids[val])


def test_zero_fraction_means_no_validation(sample):
    train_idx, _ = split_indices(sample, "image", fold=0)
    fit, val = validation_split(sample, train_idx, "image", 0.0)
    assert len(val) == 0 and np.array_equal(fit, train_idx)
    with pytest.raises(ValueError, match="val_fraction"):
        TrainConfig(dataset="d", out="o", val_fraction=1.0)


def test_run_records_disjoint_validation_and_test_scenes(cornell_sample_dir, tmp_path):
    result = train(TrainConfig(
        dataset=str(cornell_sample_dir), out=str(tmp_path), model="fvit_grasp_tiny", img_size=64,
        crop_size=240, batch_size=4, max_steps=2, epochs=-1, num_workers=0, progress_bar=False,
        val_fraction=0.25,
    ))
    meta = json.loads((tmp_path / "best.json").read_text())["metadata"]
    split = meta["split"]
    assert meta["selection"] == "validation" and len(split["val_scene_ids"]) == 2
    assert not set(split["val_scene_ids"]) & set(split["test_scene_ids"])
    assert result.best_val_accuracy is not None  # validation ran, on the validation part
    from fvitgrasp.evaluation.evaluate import evaluate

    fitted = evaluate(result.last_path, cornell_sample_dir, split="train", progress=False)
    assert fitted["n_images"] == 6  # 10 scenes - 2 test - 2 validation
    assert not {r["scene_id"] for r in fitted["images"]} & set(split["val_scene_ids"])


def test_evaluate_warns_about_test_fold_selection(cornell_sample_dir, tmp_path):
    from fvitgrasp.evaluation.evaluate import evaluate
    from fvitgrasp.models.checkpoint_io import save_checkpoint
    from fvitgrasp.models.registry import create_model

    model = create_model("fvit_grasp_tiny", head_type="rect", img_size=64)
    split = {"mode": "image", "fold": 0, "folds": 5, "seed": 0}
    base = {"head_type": "rect", "img_size": 64, "crop_size": 240, "split": split}
    old = save_checkpoint(tmp_path / "old.safetensors", model, {**base, "val_accuracy": 0.5})
    new = save_checkpoint(tmp_path / "new.safetensors", model,
                          {**base, "val_accuracy": 0.5, "selection": "validation"})
    with pytest.warns(UserWarning, match="optimistic"):
        report = evaluate(old, cornell_sample_dir, progress=False)
    assert any("optimistic" in w for w in report["warnings"])
    assert not evaluate(new, cornell_sample_dir, progress=False)["warnings"]


def test_object_table_is_recorded_absolute(cornell_sample_dir, sample, tmp_path, monkeypatch):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "z.txt").write_text(
        "".join(f"{sid} obj{k // 2}\n" for k, sid in enumerate(sample.scene_ids)))
    monkeypatch.chdir(tmp_path / "data")
    result = train(TrainConfig(
        dataset=str(cornell_sample_dir), out=str(tmp_path / "run"), model="fvit_grasp_tiny",
        img_size=64, crop_size=240, batch_size=8, max_steps=1, epochs=-1, num_workers=0,
        progress_bar=False, split="object", object_ids="z.txt",
    ))
    recorded = json.loads((tmp_path / "run" / "last.json").read_text())["metadata"]["split"]
    assert recorded["object_ids"] == str(tmp_path / "data" / "z.txt")
    monkeypatch.chdir(tmp_path)  # evaluate from elsewhere still finds the table
    from fvitgrasp.evaluation.evaluate import evaluate

    report = evaluate(result.last_path, cornell_sample_dir, progress=False)
    assert not report["warnings"]
    assert sorted(r["scene_id"] for r in report["images"]) == sorted(recorded["test_scene_ids"])


def _symlinked_scenes(src, dst, stems):
    dst.mkdir()
    for path in src.iterdir():
        if path.name[:7] in stems:
            (dst / path.name).symlink_to(path)
    return dst


def test_a_validation_folder_judges_and_every_training_scene_fits(cornell_sample_dir, tmp_path):
    stems = sorted({p.name[:7] for p in cornell_sample_dir.glob("pcd*r.png")})
    train_dir = _symlinked_scenes(cornell_sample_dir, tmp_path / "train", set(stems[:7]))
    val_dir = _symlinked_scenes(cornell_sample_dir, tmp_path / "val", set(stems[7:]))
    result = train(TrainConfig(
        dataset=str(train_dir), out=str(tmp_path / "run"), model="fvit_grasp_tiny", img_size=64,
        crop_size=240, batch_size=4, max_steps=2, epochs=-1, num_workers=0, progress_bar=False,
        split="all", val_fraction=0.0, val_dataset=str(val_dir),
    ))
    meta = json.loads((tmp_path / "run" / "best.json").read_text())["metadata"]
    assert meta["selection"] == "validation" and result.best_val_accuracy is not None
    assert meta["split"]["val_dataset"] == str(val_dir.resolve())
    assert sorted(meta["split"]["val_scene_ids"]) == stems[7:]
    from fvitgrasp.evaluation.evaluate import evaluate

    fitted = evaluate(result.last_path, train_dir, split="train", progress=False)
    assert fitted["n_images"] == 7  # nothing of the training folder was held out


def test_a_validation_folder_is_checked(cornell_sample_dir, tmp_path):
    common = dict(out=str(tmp_path / "run"), model="fvit_grasp_tiny", img_size=64, crop_size=240,
                  batch_size=4, max_steps=1, epochs=-1, num_workers=0, progress_bar=False, split="all")
    with pytest.raises(ValueError, match="not both"):
        TrainConfig(dataset=str(cornell_sample_dir), val_dataset=str(tmp_path), val_fraction=0.1, **common)
    with pytest.raises(ValueError, match="is the training folder"):
        train(TrainConfig(dataset=str(cornell_sample_dir), val_dataset=str(cornell_sample_dir),
                          val_fraction=0.0, **common))
    with pytest.raises(ValueError, match="nope: no such folder"):
        train(TrainConfig(dataset=str(cornell_sample_dir), val_dataset=str(tmp_path / "nope"),
                          val_fraction=0.0, **common))


@pytest.mark.parametrize("argv, fraction, folder", [
    ([], 0.1, None),
    (["--val-dataset", "held_out"], 0.0, "held_out"),
    (["--val-fraction", "0.2"], 0.2, None),
])
def test_the_command_line_validates_on_a_folder_or_a_part(argv, fraction, folder):
    from fvitgrasp.cli.main import build_parser
    from fvitgrasp.cli.train import config_from_args

    args = build_parser().parse_args(["train", "--dataset", "d", "--out", "o", *argv])
    config = config_from_args(args, 0, "o")
    assert (config.val_fraction, config.val_dataset) == (fraction, folder)
