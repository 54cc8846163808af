"""Typed, JSON-serialisable settings of one training run (light: no torch import).

Every option of ``fvitgrasp train`` is a field here, so a run is reproducible from the
``train_config`` block its exported checkpoint carries.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fvitgrasp.data.augment import CROP_CENTRES

SPLIT_MODES = ("image", "object", "all")  # "all": no test fold (the test set is another folder)
HEAD_TYPES = ("rect", "rect_cossin", "polygon", "rect_cossin_mh")
LOSSES = ("smooth_l1", "mse")
POSITIVE_MODES = ("random", "nearest", "first")


@dataclass
class AugmentConfig:
    """Random joint image + rectangle augmentation applied to training samples.

    ``enabled=False`` trains on the same deterministic centre crop that evaluation uses.
    """

    enabled: bool = True
    max_rotation_deg: float = 30.0
    max_translation_px: float = 20.0
    zoom_range: tuple[float, float] = (0.9, 1.1)
    # brightness, contrast and saturation factors drawn in [1 - j, 1 + j], hue shift in
    # [-j/4, j/4] (torchvision's ColorJitter); 0: off (the Cornell recipe)
    colour_jitter: float = 0.0


@dataclass
class TrainConfig:
    """One training run: data, protocol, model, optimiser, trainer and output.

    Paths are strings so that the config round-trips through JSON unchanged.
    """

    dataset: str
    out: str
    model: str = "fvit_grasp_s"
    head: str = "rect"
    # protocol: k-fold cross-validation, ``split`` mode, this run trains on the other folds
    split: str = "image"
    fold: int = 0
    folds: int = 5
    split_seed: int = 0
    # share of the training folds held out for validation (model selection: best.safetensors);
    # the test fold is never seen during training, not even for selection. 0: no validation.
    val_fraction: float = 0.1
    # validate on every scene of this folder instead (scenes of seeds that neither this run nor
    # the weights it starts from trained on); val_fraction must then be 0
    val_dataset: str | None = None
    object_ids: str | None = None  # Cornell object-id table for object-wise splits
    # leave out the scenes a synthetic dataset's manifest marks ``graspable: false`` (their
    # labels are the geometric search's best guesses on an object no two-finger grasp holds)
    skip_ungraspable: bool = False
    # "random" (Cornell protocol: one random positive per image per epoch), "nearest" (the
    # loss is taken against the positive nearest to the prediction: for scenes with many
    # valid grasps, e.g. a can's full circle of angles), or "first" (debugging / overfit)
    positive: str = "random"
    # scenes are drawn with probability proportional to (their positives)^-weight_by_positives:
    # a scene with few valid grasps (an object against a wall, whose grasps must close along
    # it) comes up more often than one with a full circle of them; 0: uniform epochs
    weight_by_positives: float = 0.0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # model input
    img_size: int = 224
    crop_size: int = 360
    crop_centre: str = "image"
    pretrained: str | None = None
    # a project checkpoint (path or shipped name, e.g. "drake-bin") whose weights start the
    # run: fine-tuning; its model, head and input size must be this run's
    init: str | None = None
    # LITv2's deformable token merging: "gather" (bilinear grid_sample + matmul, exact, about
    # twice as fast to train on a CPU) or "torchvision" (its deform_conv2d kernel)
    deform_impl: str = "gather"
    # optimisation
    epochs: int = 100
    max_steps: int = -1
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 0.05
    warmup_steps: int = 0
    loss: str = "smooth_l1"
    seed: int = 0
    # trainer
    precision: str = "32-true"
    accelerator: str = "auto"
    devices: str = "auto"
    strategy: str = "auto"
    num_nodes: int = 1
    num_workers: int = 2
    val_every: int = 1
    checkpoint_every: int = 50
    progress_bar: bool = True
    resume: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.augment, dict):
            aug = dict(self.augment)
            if "zoom_range" in aug:
                aug["zoom_range"] = tuple(aug["zoom_range"])
            self.augment = AugmentConfig(**aug)
        checks = [
            (self.split in SPLIT_MODES, f"split must be one of {SPLIT_MODES}, found {self.split!r}"),
            (self.head in HEAD_TYPES, f"head must be one of {HEAD_TYPES}, found {self.head!r}"),
            (self.loss in LOSSES, f"loss must be one of {LOSSES}, found {self.loss!r}"),
            (self.deform_impl in ("gather", "torchvision"),
             f"deform_impl must be 'gather' or 'torchvision', found {self.deform_impl!r}"),
            (self.crop_centre in CROP_CENTRES,
             f"crop_centre must be one of {CROP_CENTRES}, found {self.crop_centre!r}"),
            (self.positive in POSITIVE_MODES,
             f"positive must be one of {POSITIVE_MODES}, found {self.positive!r}"),
            (self.augment.max_translation_px >= 0,
             f"augment.max_translation_px must be >= 0, found {self.augment.max_translation_px}"),
            (0 <= self.augment.colour_jitter < 1,
             f"augment.colour_jitter must be in [0, 1), found {self.augment.colour_jitter}"),
            (0.0 <= self.val_fraction < 1.0,
             f"val_fraction must be in [0, 1), found {self.val_fraction}"),
            (self.folds >= 2, f"folds must be >= 2, found {self.folds}"),
            (0 <= self.fold < self.folds, f"fold must be in [0, {self.folds}), found {self.fold}"),
            (self.img_size > 0 and self.img_size % 32 == 0,
             f"img_size must be a positive multiple of 32, found {self.img_size}"),
            (not (self.init and self.pretrained),
             "give init (a whole fvitgrasp model) or pretrained (an ImageNet backbone), not both"),
            (self.crop_size > 0, f"crop_size must be positive, found {self.crop_size}"),
            (not (self.val_dataset and self.val_fraction > 0),
             f"val_dataset {self.val_dataset!r} and val_fraction {self.val_fraction}: validate on a "
             "folder or on a part of the training folds, not both (val_fraction 0 with val_dataset)"),
            (self.weight_by_positives >= 0,
             f"weight_by_positives must be >= 0, found {self.weight_by_positives}"),
            (self.batch_size > 0, f"batch_size must be positive, found {self.batch_size}"),
            (self.lr > 0, f"lr must be positive, found {self.lr}"),
            (self.epochs > 0 or self.max_steps > 0, "give epochs > 0 or max_steps > 0"),
            (self.max_steps == -1 or self.max_steps > 0,
             f"max_steps must be -1 (no limit) or positive, found {self.max_steps}"),
            (self.weight_decay >= 0, f"weight_decay must be >= 0, found {self.weight_decay}"),
            (self.warmup_steps >= 0, f"warmup_steps must be >= 0, found {self.warmup_steps}"),
            (self.val_every >= 1, f"val_every must be >= 1 (epochs), found {self.val_every}"),
            (self.num_workers >= 0, f"num_workers must be >= 0, found {self.num_workers}"),
            (self.num_nodes >= 1, f"num_nodes must be >= 1, found {self.num_nodes}"),
            (self.checkpoint_every > 0,
             f"checkpoint_every must be positive, found {self.checkpoint_every}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    @property
    def out_dir(self) -> Path:
        return Path(self.out)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig keys {unknown}; known keys: {sorted(known)}")
        return cls(**data)
