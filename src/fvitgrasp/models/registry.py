"""Named grasp-model configurations and the one function that builds them.

A :class:`ModelConfig` is a small JSON-serialisable dataclass (saved beside every
checkpoint); :func:`create_model` turns a registered name plus overrides into a
:class:`GraspModel` = backbone + :class:`~fvitgrasp.models.heads.GraspHead`.

Registered names:

==================  =====================================================================
``fvit_grasp_s``    LITv2-S backbone (96-192-384-768, depths 2-2-6-2, heads 3-6-12-24,
                    alpha 0.9, windows 0-0-2-1) + paper head. The default.
``fvit_grasp_m``    LITv2-M (stage 3 depth 18).
``fvit_grasp_b``    LITv2-B (128-256-512-1024, depths 2-2-18-2, heads 4-8-16-32).
``fvit_grasp_tiny`` The official tiny test structure (32-64-128-256, depths 1-1-2-1,
                    heads 1-2-4-8) with a small head (64, 32), 64x64 input: for tests.
``fvit_grasp_xs``   A narrow, shallow LITv2 (48-96-192-384, depths 1-1-3-1, heads 1-2-4-8) with
                    a (1024, 512) head: trains on a 2-core CPU (the shipped ``drake-bin``).
``resnet50``        torchvision ResNet-50 (``weights=None``, no downloads), its ``fc``
                    removed, the same paper head on its 2048-d pooled feature: the baseline.
==================  =====================================================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fvitgrasp.models.heads import HEAD_OUT_DIMS, GraspHead
from fvitgrasp.models.litv2 import LITv2, LITv2Config, load_official_backbone

__all__ = ["ModelConfig", "GraspModel", "create_model", "create_model_from_config", "list_models", "get_config"]


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild a grasp model (no weights).

    ``img_size`` is ``(height, width)`` of the network input used by training and
    inference preprocessing; the LITv2 backbone itself accepts any multiple of 32.
    The LITv2 fields are ignored for ``backbone="resnet50"``.
    """

    name: str = "fvit_grasp_s"
    backbone: str = "litv2"  # "litv2" | "resnet50"
    # the backbone's defaults are LITv2-S's, taken from LITv2Config so they cannot drift
    embed_dim: int = LITv2Config.embed_dim
    depths: tuple[int, ...] = LITv2Config.depths
    num_heads: tuple[int, ...] = LITv2Config.num_heads
    alpha: float = LITv2Config.alpha
    local_ws: tuple[int, ...] = LITv2Config.local_ws
    mlp_ratio: float = LITv2Config.mlp_ratio
    drop_path_rate: float = 0.1  # stochastic depth while training (LITv2Config's default is 0.0)
    head_type: str = "rect"
    head_hidden: tuple[int, ...] = (2048, 1024)
    head_dropout: float = 0.1
    img_size: tuple[int, int] = (224, 224)
    # what the head sees: "mean" = the globally pooled feature (the paper's head); "spatial" =
    # each position of the final (H/32 x W/32) map projected to head_spatial_channels and
    # flattened, so the head knows *where* features are (LITv2 has no absolute position
    # embedding; a pooled feature must learn to encode position through padding effects)
    head_pool: str = "mean"
    head_spatial_channels: int = 16

    def __post_init__(self) -> None:
        # normalise lists (from JSON / YAML) to tuples so configs compare and hash
        for f in ("depths", "num_heads", "local_ws", "head_hidden", "img_size"):
            value = getattr(self, f)
            if isinstance(value, int):
                value = (value, value) if f == "img_size" else (value,)
            object.__setattr__(self, f, tuple(int(v) for v in value))
        if self.backbone not in ("litv2", "resnet50"):
            raise ValueError(f"ModelConfig.backbone must be 'litv2' or 'resnet50', got {self.backbone!r}")
        if self.head_type not in HEAD_OUT_DIMS:
            raise ValueError(f"ModelConfig.head_type must be one of {sorted(HEAD_OUT_DIMS)}, got {self.head_type!r}")
        if self.head_pool not in ("mean", "spatial"):
            raise ValueError(f"ModelConfig.head_pool must be 'mean' or 'spatial', got {self.head_pool!r}")
        if self.head_pool == "spatial" and self.backbone != "litv2":
            raise ValueError("ModelConfig.head_pool 'spatial' needs the litv2 backbone")
        if self.head_spatial_channels < 1:
            raise ValueError(f"ModelConfig.head_spatial_channels must be >= 1, got {self.head_spatial_channels}")
        if len(self.img_size) != 2 or any(s <= 0 or s % 32 for s in self.img_size):
            raise ValueError(f"ModelConfig.img_size must be (height, width), positive multiples of 32, got {self.img_size}")

    @property
    def out_dim(self) -> int:
        return HEAD_OUT_DIMS[self.head_type]

    def litv2_config(self) -> LITv2Config:
        return LITv2Config(
            embed_dim=self.embed_dim,
            depths=self.depths,
            num_heads=self.num_heads,
            alpha=self.alpha,
            local_ws=self.local_ws,
            mlp_ratio=self.mlp_ratio,
            drop_path_rate=self.drop_path_rate,
            num_classes=0,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        """Inverse of :meth:`to_dict`; ``ValueError`` naming unknown keys."""
        if not isinstance(data, dict):
            raise ValueError(f"ModelConfig.from_dict expects a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"ModelConfig: unknown keys {unknown}; known keys are {sorted(known)}")
        for f in fields(cls):  # a hand-edited file: name the key, the type wanted and the value found
            if f.name not in data or f.default is dataclasses.MISSING:
                continue
            value, default = data[f.name], f.default
            if isinstance(default, tuple):
                ok = isinstance(value, (list, tuple, int)) and not isinstance(value, bool) and all(
                    isinstance(v, int) and not isinstance(v, bool) for v in (value if isinstance(value, (list, tuple)) else [value]))
                wanted = "a list of integers"
            elif isinstance(default, bool):
                ok, wanted = isinstance(value, bool), "true or false"
            elif isinstance(default, float):
                ok, wanted = isinstance(value, (int, float)) and not isinstance(value, bool), "a number"
            elif isinstance(default, int):
                ok, wanted = isinstance(value, int) and not isinstance(value, bool), "an integer"
            elif isinstance(default, str):
                ok, wanted = isinstance(value, str), "a string"
            else:
                continue
            if not ok:
                raise ValueError(f"ModelConfig: {f.name!r} must be {wanted}, found {value!r}")
        return cls(**data)


class GraspModel(nn.Module):
    """Backbone -> pooled feature -> :class:`GraspHead`.

    ``forward(x)``: ``x`` is a ``(B, 3, H, W)`` float batch, ImageNet-normalised; returns
    ``(B, config.out_dim)``. Raises ``ValueError`` on a batch of the wrong rank, dtype,
    channel count (or, for LITv2, a size that is not a multiple of 32).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        if config.backbone == "litv2":
            self.backbone: nn.Module = LITv2(config.litv2_config())
            feature_dim = self.backbone.num_features
        else:
            self.backbone = _resnet50_backbone()
            feature_dim = 2048
        self.feature_dim = feature_dim
        self.spatial = None
        if config.head_pool == "spatial":
            h, w = (s // 32 for s in config.img_size)
            self.spatial = nn.Linear(feature_dim, config.head_spatial_channels)
            feature_dim = h * w * config.head_spatial_channels
        self.head = GraspHead(feature_dim, config.head_type, config.head_hidden, config.head_dropout)

    @property
    def out_dim(self) -> int:
        return self.head.out_dim

    def check_input(self, x: torch.Tensor) -> None:
        """Clear ``ValueError`` for inputs the network cannot take."""
        if isinstance(self.backbone, LITv2):
            self.backbone.check_input(x)
            return
        if not isinstance(x, torch.Tensor) or x.ndim != 4:
            raise ValueError(f"{self.config.name} expects a (B, 3, H, W) tensor, got {getattr(x, 'shape', type(x).__name__)}")
        if not x.is_floating_point():
            raise ValueError(f"{self.config.name} expects a floating-point, ImageNet-normalised batch, got dtype {x.dtype}")
        if x.shape[1] != 3:
            raise ValueError(f"{self.config.name} expects 3 input channels, got {x.shape[1]} (shape {tuple(x.shape)})")

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        if self.spatial is not None:
            expected = tuple(self.config.img_size)
            if tuple(x.shape[-2:]) != expected:
                raise ValueError(f"{self.config.name} (spatial head) takes {expected[1]}x{expected[0]} inputs "
                                 f"only, got {x.shape[-1]}x{x.shape[-2]}")
            return self.spatial(self.backbone.forward_map(x)).flatten(1)
        if isinstance(self.backbone, LITv2):
            return self.backbone.forward_features(x)
        self.check_input(x)
        return self.backbone(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.forward_features(x))


def _resnet50_backbone() -> nn.Module:
    """torchvision ResNet-50, random init (no download), classification ``fc`` removed."""
    from torchvision.models import resnet50

    net = resnet50(weights=None)
    net.fc = nn.Identity()
    return net


# --------------------------------------------------------------------------------------
# Named configurations
# --------------------------------------------------------------------------------------

_CONFIGS: dict[str, ModelConfig] = {
    "fvit_grasp_s": ModelConfig(name="fvit_grasp_s", embed_dim=96, depths=(2, 2, 6, 2), num_heads=(3, 6, 12, 24), drop_path_rate=0.1),
    "fvit_grasp_m": ModelConfig(name="fvit_grasp_m", embed_dim=96, depths=(2, 2, 18, 2), num_heads=(3, 6, 12, 24), drop_path_rate=0.2),
    "fvit_grasp_b": ModelConfig(name="fvit_grasp_b", embed_dim=128, depths=(2, 2, 18, 2), num_heads=(4, 8, 16, 32), drop_path_rate=0.3),
    "fvit_grasp_tiny": ModelConfig(
        name="fvit_grasp_tiny", embed_dim=32, depths=(1, 1, 2, 1), num_heads=(1, 2, 4, 8),
        drop_path_rate=0.0, head_hidden=(64, 32), img_size=(64, 64),
    ),
    # a narrow LITv2 (half of S's width, shallower) for CPU training on the simulated domain,
    # with the spatial head: objects anywhere in a bin (see head_pool)
    "fvit_grasp_xs": ModelConfig(
        name="fvit_grasp_xs", embed_dim=48, depths=(1, 1, 3, 1), num_heads=(1, 2, 4, 8),
        drop_path_rate=0.0, head_hidden=(1024, 512), head_pool="spatial",
    ),
    "resnet50": ModelConfig(name="resnet50", backbone="resnet50", drop_path_rate=0.0),
}


def list_models() -> list[str]:
    """Registered model names."""
    return list(_CONFIGS)


def get_config(name: str, **overrides: Any) -> ModelConfig:
    """The registered :class:`ModelConfig` ``name`` with field ``overrides`` applied."""
    if name not in _CONFIGS:
        raise ValueError(f"unknown model {name!r}; registered models: {', '.join(_CONFIGS)}")
    known = {f.name for f in fields(ModelConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise ValueError(f"unknown model override(s) {bad}; ModelConfig fields are {sorted(known)}")
    return replace(_CONFIGS[name], **overrides)


def create_model_from_config(config: ModelConfig) -> GraspModel:
    """Build (randomly initialised) :class:`GraspModel` from a config."""
    return GraspModel(config)


def create_model(name: str = "fvit_grasp_s", pretrained: str | Path | None = None, **overrides: Any) -> GraspModel:
    """Build registered model ``name`` with ``ModelConfig`` ``overrides`` (e.g. ``head_type``).

    ``pretrained``: optional path to an **official** LITv2 ImageNet checkpoint
    (``{"model": state_dict}``) to initialise the backbone from (strict, minus the
    ImageNet head; see :func:`fvitgrasp.models.litv2.load_official_backbone`).
    """
    model = GraspModel(get_config(name, **overrides))
    if pretrained is not None:
        if model.config.backbone != "litv2":
            raise ValueError(f"pretrained= loads official LITv2 weights; model {name!r} has backbone {model.config.backbone!r}")
        load_official_backbone(model, pretrained)
    return model
