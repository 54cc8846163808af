"""The LightningModule that fits a grasp model: loss, optimiser, schedule, validation metric.

Loss: smooth-L1 (default) or MSE on the head's normalised targets
(:mod:`fvitgrasp.models.encoding`), i.e. on ``(cos 2theta, sin 2theta)`` for the
``rect_cossin`` head. Optimiser: AdamW, no weight decay on biases and normalisation
weights; learning rate: optional linear warm-up, then cosine decay to zero over the run's
stepping batches. Validation: the Cornell rectangle metric
(:func:`fvitgrasp.geometry.metric.grasp_success`) of the one predicted rectangle per image
against all positives, in the scene's own pixels, on un-augmented centre crops.
"""

from __future__ import annotations

import math
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torchmetrics.aggregation import MeanMetric

from fvitgrasp.geometry.metric import grasp_success, iou_matrix
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.encoding import decode_outputs
from fvitgrasp.models.registry import create_model


def warmup_cosine(step: int, warmup_steps: int, total_steps: int) -> float:
    """Learning-rate factor: linear ramp over ``warmup_steps``, then cosine from 1 to 0."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / span)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def score_predictions(
    pred_input: GraspRects, A_list: list[np.ndarray], positives: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, list[GraspRects]]:
    """Per image: success, best IoU with any positive, prediction in scene pixels.

    ``pred_input`` holds one rectangle per image in model-input pixels; ``A_list[i]`` maps
    scene ``i``'s pixels to the input, so the prediction is carried back through its inverse
    (a similarity map, which leaves IoU and angle differences unchanged).
    """
    successes = np.zeros(len(pred_input), dtype=bool)
    best_iou = np.zeros(len(pred_input), dtype=np.float64)
    in_scene: list[GraspRects] = []
    for i in range(len(pred_input)):
        pred = pred_input[[i]].transformed(np.linalg.inv(np.asarray(A_list[i], dtype=np.float64)))
        gt = GraspRects(np.asarray(positives[i], dtype=np.float64).reshape(-1, 5))
        in_scene.append(pred)
        if len(gt) == 0:
            continue
        successes[i] = bool(grasp_success(pred, gt)[0])
        best_iou[i] = float(np.max(iou_matrix(pred, gt)))
    return successes, best_iou, in_scene


class GraspLitModule(L.LightningModule):
    """Wraps a :class:`~fvitgrasp.models.registry` grasp model for Lightning.

    ``self.model`` is the plain ``GraspModel`` (what gets exported); the module adds only
    the training logic.
    """

    def __init__(
        self,
        model_name: str = "fvit_grasp_s",
        head_type: str = "rect",
        img_size: int = 224,
        lr: float = 1e-4,
        weight_decay: float = 0.05,
        warmup_steps: int = 0,
        loss: str = "smooth_l1",
        pretrained: str | None = None,
        deform_impl: str = "gather",
    ) -> None:
        super().__init__()
        if loss not in ("smooth_l1", "mse"):
            raise ValueError(f"loss must be 'smooth_l1' or 'mse', found {loss!r}")
        self.save_hyperparameters()
        self.model = create_model(model_name, head_type=head_type, img_size=img_size)
        from fvitgrasp.models.litv2 import DeformConv2dPack

        for m in self.model.modules():  # the same function either way; gather trains faster
            if isinstance(m, DeformConv2dPack):
                m.impl = deform_impl
        if pretrained:
            self.load_pretrained(pretrained)
        self.val_accuracy = MeanMetric()
        self.val_best_iou = MeanMetric()

    def load_pretrained(self, path: str) -> None:
        """Initialise the backbone from an official LITv2 ImageNet checkpoint file."""
        if not self.hparams.model_name.startswith("fvit_grasp"):
            raise ValueError(
                f"--pretrained loads official LITv2 weights; model {self.hparams.model_name!r} "
                "has no LITv2 backbone"
            )
        from fvitgrasp.models.litv2 import load_official_backbone

        load_official_backbone(self.model, path)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)

    def _loss(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        pred = pred.float()
        if self.hparams.loss == "mse":
            return F.mse_loss(pred, target)
        return F.smooth_l1_loss(pred, target, beta=0.1)

    def _nearest_loss(self, pred: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Mean over the batch of the loss against each image's nearest valid target.

        ``targets`` (B, P, D) with ``mask`` (B, P): a scene with many valid grasps (a can's
        full circle of angles) pulls the prediction to the closest one instead of to their
        average, which need not be a grasp at all.
        """
        pred = pred.float()[:, None, :].expand_as(targets)
        if self.hparams.loss == "mse":
            per = F.mse_loss(pred, targets, reduction="none")
        else:
            per = F.smooth_l1_loss(pred, targets, beta=0.1, reduction="none")
        per = per.mean(dim=2).masked_fill(~mask, float("inf"))
        best = per.min(dim=1).values
        return best[torch.isfinite(best)].mean()

    def training_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
        if len(batch) == 3:  # positive="nearest": all positives, padded, with a mask
            images, targets, mask = batch
            loss = self._nearest_loss(self.model(images), targets, mask)
        else:
            images, targets = batch
            loss = self._loss(self.model(images), targets)
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True,
                 batch_size=len(images), sync_dist=True)
        return loss

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        out = self.model(batch["image"])
        size = self.hparams.img_size
        pred = decode_outputs(out, self.hparams.head_type, (size, size))
        successes, best_iou, _ = score_predictions(pred, batch["A"], batch["positives"])
        self.val_accuracy.update(torch.as_tensor(successes, dtype=torch.float32, device=self.device))
        self.val_best_iou.update(torch.as_tensor(best_iou, dtype=torch.float32, device=self.device))
        self.log("val/accuracy", self.val_accuracy, on_epoch=True, prog_bar=True)
        self.log("val/best_iou", self.val_best_iou, on_epoch=True)

    def configure_optimizers(self):
        decay, no_decay = [], []
        for name, param in self.model.named_parameters():
            if not param.requires_grad:
                continue
            (no_decay if param.ndim <= 1 or name.endswith(".bias") else decay).append(param)
        optimizer = torch.optim.AdamW(
            [
                {"params": decay, "weight_decay": self.hparams.weight_decay},
                {"params": no_decay, "weight_decay": 0.0},
            ],
            lr=self.hparams.lr,
        )
        total = int(self.trainer.estimated_stepping_batches)
        warmup = int(self.hparams.warmup_steps)
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda step: warmup_cosine(step, warmup, total)
        )
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
