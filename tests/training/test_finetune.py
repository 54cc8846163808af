"""Fine-tuning (``--init``: a whole fvitgrasp model starts the run) and leaving out the
scenes a synthetic manifest calls ungraspable (``--skip-ungraspable``)."""

from __future__ import annotations

import json
import shutil

import lightning as L
import numpy as np
import pytest
import torch

from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.training.config import TrainConfig
from fvitgrasp.training.trainer import drop_ungraspable, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class WeightsAtStart(L.Callback):
    """Keeps a copy of the model's weights as training starts (after any init or resume)."""

    def __init__(self):
        self.state = None

    def on_train_start(self, trainer, pl_module):
        self.state = {k: v.detach().clone() for k, v in pl_module.model.state_dict().items()}


def _config(dataset, out, **kw) -> TrainConfig:
    base = dict(dataset=str(dataset), out=str(out), model="fvit_grasp_tiny", head="rect_cossin",
                img_size=64, crop_size=240, batch_size=4, max_steps=2, epochs=-1, num_workers=0,
                progress_bar=False, val_fraction=0.0)
    base.update(kw)
    return TrainConfig(**base)


def test_init_starts_from_the_checkpoints_weights(cornell_sample_dir, tmp_path):
    from safetensors.torch import load_file

    first = train(_config(cornell_sample_dir, tmp_path / "a", seed=1))
    seen = WeightsAtStart()
    train(_config(cornell_sample_dir, tmp_path / "b", seed=2, init=str(first.last_path)), callbacks=[seen])
    saved = load_file(str(first.last_path))
    assert set(saved) == set(seen.state)
    for k, v in saved.items():
        torch.testing.assert_close(seen.state[k], v, msg=k)
    fresh = WeightsAtStart()  # the same seed without --init starts elsewhere
    train(_config(cornell_sample_dir, tmp_path / "c", seed=2), callbacks=[fresh])
    assert any(not torch.equal(fresh.state[k], v) for k, v in saved.items() if v.is_floating_point())
    recorded = json.loads((tmp_path / "b" / "train_config.json").read_text())
    assert recorded["init"] == str(first.last_path)


def test_init_of_another_head_is_refused_naming_it(cornell_sample_dir, tmp_path):
    first = train(_config(cornell_sample_dir, tmp_path / "a"))
    with pytest.raises(ValueError, match=r"head_type 'rect_cossin' there, 'rect' here"):
        train(_config(cornell_sample_dir, tmp_path / "b", head="rect", init=str(first.last_path)))
    assert not (tmp_path / "b" / "last.safetensors").exists()


def test_a_multi_hypothesis_head_starts_from_a_one_rectangle_checkpoint_and_predicts_one(cornell_sample_dir, tmp_path):
    from fvitgrasp.data.images import read_rgb
    from fvitgrasp.inference import GraspDetector

    first = train(_config(cornell_sample_dir, tmp_path / "a"))
    seen = WeightsAtStart()
    multi = train(_config(cornell_sample_dir, tmp_path / "b", head="rect_cossin_mh", init=str(first.last_path)),
                  callbacks=[seen])
    from safetensors.torch import load_file

    saved = load_file(str(first.last_path))
    same = [k for k in saved if k in seen.state and seen.state[k].shape == saved[k].shape]
    assert len(same) == len(saved) - 2  # all but the last layer's weight and bias
    for k in same:
        torch.testing.assert_close(seen.state[k], saved[k], msg=k)
    detector = GraspDetector.from_checkpoint(multi.last_path, refiner=None)
    scene = CornellDataset(cornell_sample_dir)[0]
    rect = detector.predict(read_rgb(scene.rgb_path))
    assert rect.array.shape == (1, 5)


def test_a_multi_hypothesis_head_trains_from_scratch_with_every_hypothesis_at_the_mean_target(cornell_sample_dir, tmp_path):
    from fvitgrasp.models.encoding import HYPOTHESES, split_hypotheses

    seen = WeightsAtStart()
    train(_config(cornell_sample_dir, tmp_path / "a", head="rect_cossin_mh"), callbacks=[seen])
    bias = [v for k, v in seen.state.items() if k.startswith("head.") and k.endswith(".bias")][-1]
    rects, scores = split_hypotheses(bias[None])
    assert torch.count_nonzero(scores) == 0
    for k in range(1, HYPOTHESES):
        torch.testing.assert_close(rects[0, k], rects[0, 0])
    assert 0.0 < float(rects[0, 0, 0]) < 1.0  # a centre inside the input, not the bias' 0


def test_init_and_pretrained_together_are_refused():
    with pytest.raises(ValueError, match="not both"):
        TrainConfig(dataset="d", out="o", init="a.safetensors", pretrained="litv2_s.pth")


def _with_manifest(cornell_sample_dir, root, graspable: dict[str, bool]):
    shutil.copytree(cornell_sample_dir, root)
    scenes = {sid: {"object": "003_cracker_box", "graspable": ok} for sid, ok in graspable.items()}
    (root / "manifest.json").write_text(json.dumps({"config": {}, "scenes": scenes}))
    return CornellDataset(root)


def test_skip_ungraspable_drops_exactly_the_scenes_marked_so(cornell_sample_dir, tmp_path):
    ids = CornellDataset(cornell_sample_dir).scene_ids
    marks = {sid: k % 3 != 0 for k, sid in enumerate(ids)}  # every third one ungraspable
    ds = _with_manifest(cornell_sample_dir, tmp_path / "synth", marks)
    kept = drop_ungraspable(ds, np.arange(len(ds)))
    assert [ds[int(i)].scene_id for i in kept] == [sid for sid in ids if marks[sid]]
    # through a run: the validation part is drawn from the graspable scenes only
    train(_config(ds.root, tmp_path / "run", skip_ungraspable=True, val_fraction=0.5, split="all"))
    meta = json.loads((tmp_path / "run" / "last.json").read_text())["metadata"]
    val = meta["split"]["val_scene_ids"]
    assert val and all(marks[sid] for sid in val)


def test_skip_ungraspable_without_a_manifest_says_so(cornell_sample_dir, tmp_path):
    with pytest.raises(ValueError, match="no synthetic-dataset manifest.json"):
        train(_config(cornell_sample_dir, tmp_path / "run", skip_ungraspable=True, split="all"))
