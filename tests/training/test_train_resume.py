"""Interrupted runs resume from their last state and continue the step count."""

from __future__ import annotations

import json

import lightning as L
import pytest

from fvitgrasp.training.config import AugmentConfig, TrainConfig
from fvitgrasp.training.trainer import find_resume_checkpoint, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class StopAt(L.Callback):
    """Raises ``exc`` once the trainer has completed ``step`` optimiser steps."""

    def __init__(self, step: int, exc: type[BaseException]):
        self.step, self.exc = step, exc

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step >= self.step:
            raise self.exc(f"stop at step {trainer.global_step}")


class RecordStart(L.Callback):
    def __init__(self):
        self.start_step = None

    def on_train_start(self, trainer, pl_module):
        self.start_step = trainer.global_step


def _config(dataset, out, **kw) -> TrainConfig:
    base = dict(
        dataset=str(dataset), out=str(out), model="fvit_grasp_tiny", img_size=64, crop_size=240,
        batch_size=4, max_steps=6, epochs=-1, num_workers=0, progress_bar=False,
        checkpoint_every=2, augment=AugmentConfig(max_rotation_deg=10, max_translation_px=5),
    )
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_interrupted_run_resumes_from_its_step(cornell_sample_dir, tmp_path, exc):
    out = tmp_path / "run"
    expected = KeyboardInterrupt if exc is KeyboardInterrupt else RuntimeError
    with pytest.raises(expected):
        train(_config(cornell_sample_dir, out), callbacks=[StopAt(3, exc)])
    state = find_resume_checkpoint(out, "auto")
    assert state is not None and state.name == "on_exception.ckpt"

    start = RecordStart()
    result = train(_config(cornell_sample_dir, out, resume="auto"), callbacks=[start])
    assert start.start_step == 3
    assert result.global_step == 6
    meta = json.loads((out / "last.json").read_text())["metadata"]
    assert meta["global_step"] == 6
    assert not (out / "lightning" / "on_exception.ckpt").exists()  # stale state removed


def test_finished_run_can_be_extended(cornell_sample_dir, tmp_path):
    out = tmp_path / "run"
    first = train(_config(cornell_sample_dir, out, max_steps=2))
    assert first.global_step == 2
    start = RecordStart()
    second = train(_config(cornell_sample_dir, out, max_steps=4, resume="auto"), callbacks=[start])
    assert start.start_step == 2 and second.global_step == 4


def test_resume_path_must_exist(cornell_sample_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        train(_config(cornell_sample_dir, tmp_path, resume=str(tmp_path / "nope.ckpt")))


def test_resume_from_a_file_that_is_no_training_checkpoint_is_refused(cornell_sample_dir, tmp_path):
    import torch

    for name, write in (("notes.txt", lambda p: p.write_text("hello")),
                        ("weights.ckpt", lambda p: torch.save({"weight": torch.zeros(2)}, p))):
        path = tmp_path / name
        write(path)
        with pytest.raises(ValueError, match=f"--resume {path} is not a training checkpoint"):
            train(_config(cornell_sample_dir, tmp_path / "run", resume=str(path)))


def test_resume_from_another_runs_checkpoint_of_another_model_is_refused(cornell_sample_dir, tmp_path):
    first = train(_config(cornell_sample_dir, tmp_path / "a", max_steps=2))
    ckpt = tmp_path / "a" / "lightning" / "last.ckpt"
    assert ckpt.is_file(), first
    with pytest.raises(ValueError, match=r"holds another model .* resume with the --model, --head and --img-size"):
        train(_config(cornell_sample_dir, tmp_path / "b", max_steps=4, head="polygon", resume=str(ckpt)))


def test_resume_auto_without_state_starts_fresh(tmp_path):
    assert find_resume_checkpoint(tmp_path, "auto") is None
    assert find_resume_checkpoint(tmp_path, None) is None


def test_lightning_checkpoint_writes_are_atomic_beside_the_target(tmp_path, monkeypatch):
    """A kill while writing last.ckpt (simulated by raising inside the write) keeps the old
    file whole and leaves no temporary file behind, here or in TMPDIR."""
    import os

    import torch

    from fvitgrasp.training.export import atomic_checkpoint_io

    elsewhere = tmp_path / "tmpdir"
    elsewhere.mkdir()
    monkeypatch.setenv("TMPDIR", str(elsewhere))
    io = atomic_checkpoint_io()
    path = tmp_path / "lightning" / "last.ckpt"
    io.save_checkpoint({"global_step": 1, "w": torch.ones(3)}, path)
    assert io.load_checkpoint(path)["global_step"] == 1

    def killed(src, dst):
        raise KeyboardInterrupt("killed while renaming")

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        io.save_checkpoint({"global_step": 2, "w": torch.zeros(3)}, path)
    monkeypatch.undo()
    assert io.load_checkpoint(path)["global_step"] == 1
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.ckpt"]
    assert list(elsewhere.iterdir()) == []


def test_resume_refuses_other_data_or_model_settings(cornell_sample_dir, tmp_path):
    out = tmp_path / "run"
    train(_config(cornell_sample_dir, out, max_steps=2))
    for kw, word in ((dict(fold=1), "--fold 0 there, 1 now"), (dict(split_seed=3), "--split-seed 0 there, 3 now"),
                     (dict(head="polygon"), "--head 'rect' there, 'polygon' now"),
                     (dict(val_fraction=0.3), "--val-fraction")):
        with pytest.raises(ValueError, match=word):
            train(_config(cornell_sample_dir, out, max_steps=4, resume="auto", **kw))
    other = tmp_path / "copy"
    other.symlink_to(cornell_sample_dir, target_is_directory=True)
    with pytest.raises(ValueError, match="--dataset"):
        train(_config(other, out, max_steps=4, resume="auto"))


def test_fresh_run_over_a_finished_one_needs_overwrite(cornell_sample_dir, tmp_path):
    out = tmp_path / "run"
    train(_config(cornell_sample_dir, out, max_steps=2))
    with pytest.raises(ValueError, match="already holds a run; pass --resume to continue it or --overwrite"):
        train(_config(cornell_sample_dir, out, max_steps=2))
    with pytest.warns(UserWarning, match="--overwrite"):
        train(_config(cornell_sample_dir, out, max_steps=2), overwrite=True)


def test_resume_takes_the_furthest_valid_state_not_the_newest(tmp_path):
    import time

    import torch

    lightning_dir = tmp_path / "lightning"
    lightning_dir.mkdir()
    torch.save({"global_step": 40, "state_dict": {}}, lightning_dir / "last.ckpt")
    time.sleep(0.01)
    torch.save({"global_step": 0, "state_dict": {}}, lightning_dir / "on_exception.ckpt")  # newer, but step 0
    assert find_resume_checkpoint(tmp_path, "auto").name == "last.ckpt"
    (lightning_dir / "last.ckpt").write_bytes(b"truncated")
    assert find_resume_checkpoint(tmp_path, "auto").name == "on_exception.ckpt"
    (lightning_dir / "on_exception.ckpt").write_bytes(b"")
    with pytest.raises(ValueError, match="no resumable checkpoint loads"):
        find_resume_checkpoint(tmp_path, "auto")
