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
from fvitgrasp.models.encoding import decode_outputs, split_hypotheses
from fvitgrasp.models.registry import create_model


#: relaxed winner-takes-all: every hypothesis is also pulled to its nearest target with this
#: weight, so that none is left where no data is (a "dead" hypothesis)
RELAXED_WTA = 0.05
#: weight of the hypotheses' score loss (binary cross-entropy) beside the regression loss;
#: at 0.02 the scores learnt only which hypothesis hits most often (docs/drake-bin.md)
SCORE_WEIGHT = 0.5


def rect_metric_hits(rects: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor,
                     angle_deg: float = 30.0, overlap: float = 0.5) -> torch.Tensor:
    """``(B, K)`` bool: whether hypothesis ``k`` would pass the rectangle metric against one
    of its image's valid targets, judged (not differentiably) on the ``rect_cossin``
    encoding of a square input: the angle within ``angle_deg`` and the centre close enough
    that the target shifted by the offset keeps ``overlap`` of its area (the offset taken
    along and across the target's closing axis; IoU > 0.25 for equal rectangles needs 0.4).

    ``rects`` (B, K, 6), ``targets`` (B, P, 6), ``mask`` (B, P)."""
    theta_k = 0.5 * torch.atan2(rects[..., 3], rects[..., 2])[:, :, None]      # (B, K, 1)
    theta_p = 0.5 * torch.atan2(targets[..., 3], targets[..., 2])[:, None, :]  # (B, 1, P)
    diff = torch.remainder(theta_k - theta_p + math.pi / 2, math.pi) - math.pi / 2
    d = rects[:, :, None, :2] - targets[:, None, :, :2]                           # (B, K, P, 2)
    c, s = torch.cos(theta_p), torch.sin(theta_p)
    along = (d[..., 0] * c + d[..., 1] * s).abs()
    across = (-d[..., 0] * s + d[..., 1] * c).abs()
    w_p = targets[:, None, :, 4].abs().clamp_min(1e-6)
    h_p = targets[:, None, :, 5].abs().clamp_min(1e-6)
    kept = (1 - along / w_p).clamp_min(0) * (1 - across / h_p).clamp_min(0)
    hit = (diff.abs() <= math.radians(angle_deg)) & (kept >= overlap) & mask[:, None, :]
    return hit.any(dim=2)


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
        per = self._per_target(pred.float()[:, None, :], targets, mask)[:, 0]
        best = per.min(dim=1).values
        return best[torch.isfinite(best)].mean()

    def _per_target(self, preds: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``(B, K, P)``: the loss of each of ``preds`` (B, K, D) against each of ``targets``
        (B, P, D), averaged over D; ``inf`` where ``mask`` (B, P) marks padding."""
        B, K, D = preds.shape
        P = targets.shape[1]
        a = preds[:, :, None, :].expand(B, K, P, D)
        b = targets[:, None, :, :].expand(B, K, P, D)
        if self.hparams.loss == "mse":
            per = F.mse_loss(a, b, reduction="none")
        else:
            per = F.smooth_l1_loss(a, b, beta=0.1, reduction="none")
        return per.mean(dim=3).masked_fill(~mask[:, None, :], float("inf"))

    def _hypotheses_loss(self, out: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """A ``rect_cossin_mh`` head's loss: relaxed winner-takes-all regression (the
        hypothesis nearest to any target takes the loss, every other ``RELAXED_WTA`` of its
        own nearest) plus ``SCORE_WEIGHT`` x the binary cross-entropy of each hypothesis'
        score against whether it would count as a grasp (:func:`rect_metric_hits`).
        ``targets`` (B, P, 6) with ``mask`` (B, P), as for :meth:`_nearest_loss`."""
        rects, scores = split_hypotheses(out.float())
        nearest = self._per_target(rects, targets, mask).min(dim=2).values  # (B, K)
        keep = mask.any(dim=1)
        if not keep.any():
            return out.sum() * 0.0
        nearest, rects, scores = nearest[keep], rects[keep], scores[keep]
        regression = nearest.min(dim=1).values + RELAXED_WTA * nearest.mean(dim=1)
        hits = rect_metric_hits(rects.detach(), targets[keep], mask[keep]).float()
        score = F.binary_cross_entropy_with_logits(scores, hits)
        return regression.mean() + SCORE_WEIGHT * score

    def training_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
        multi = self.hparams.head_type == "rect_cossin_mh"
        if len(batch) == 3:  # positive="nearest": all positives, padded, with a mask
            images, targets, mask = batch
            out = self.model(images)
            loss = (self._hypotheses_loss(out, targets, mask) if multi
                    else self._nearest_loss(out, targets, mask))
        else:
            images, targets = batch
            out = self.model(images)
            loss = (self._hypotheses_loss(out, targets[:, None, :], torch.ones_like(targets[:, :1], dtype=torch.bool))
                    if multi else self._loss(out, targets))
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
