"""The learning path really learns: a handful of images is fitted to 100 % accuracy.

Four Cornell sample scenes, always their first positive, no augmentation: the tiny model
trains through the real GraspLitModule (loss, AdamW, cosine schedule) and is scored by the
module's own validation step (rectangle metric in scene pixels, un-augmented centre crop).
"""

from __future__ import annotations

import lightning as L
import numpy as np
import pytest
import torch

from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.training.config import AugmentConfig
from fvitgrasp.training.data import GraspEvaluationSet, GraspTrainingSet, InputGeometry, make_loader
from fvitgrasp.training.module import GraspLitModule

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class LossRecorder(L.Callback):
    def __init__(self):
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.losses.append(float(outputs["loss"]))


# about 25 s each on the shared 2-core machine; the second encoding is marked slow
@pytest.mark.parametrize("head", ["rect", pytest.param("rect_cossin", marks=pytest.mark.slow)])
def test_overfits_four_images(cornell_sample_dir, head):
    L.seed_everything(0, verbose=False)
    dataset = CornellDataset(cornell_sample_dir)
    indices = np.arange(4)
    geometry = InputGeometry(img_size=64, crop_size=240)
    train_set = GraspTrainingSet(dataset, indices, geometry, head,
                                 AugmentConfig(enabled=False), positive="first", cache_images=True)
    eval_set = GraspEvaluationSet(dataset, indices, geometry, cache_images=True)
    module = GraspLitModule("fvit_grasp_tiny", head, img_size=64, lr=1e-3, weight_decay=0.0)
    recorder = LossRecorder()
    trainer = L.Trainer(
        max_steps=300, accelerator="cpu", logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
        check_val_every_n_epoch=10**6, callbacks=[recorder],
    )
    eval_loader = make_loader(eval_set, 4, train=False)
    before = trainer.validate(module, eval_loader, verbose=False)[0]["val/accuracy"]

    trainer.fit(module, make_loader(train_set, 4, train=True))
    after = trainer.validate(module, eval_loader, verbose=False)[0]

    first, last = np.mean(recorder.losses[:10]), np.mean(recorder.losses[-10:])
    assert last < 0.25 * first, f"loss fell only from {first:.4f} to {last:.4f}"
    assert before < 1.0
    assert after["val/accuracy"] == 1.0, f"accuracy {after['val/accuracy']} (IoU {after['val/best_iou']:.3f})"
    # the eval-mode model reproduces the training targets closely
    module.eval()
    x = torch.stack([train_set[i][0] for i in range(4)])
    y = torch.stack([train_set[i][1] for i in range(4)])
    with torch.no_grad():
        err = (module.model(x) - y).abs().max().item()
    assert err < 0.15
