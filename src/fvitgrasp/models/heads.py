"""Grasp regression heads on a pooled backbone feature.

The FViT-Grasp paper's head: ``FC in->2048, LeakyReLU(0.1), Dropout(0.1), FC 2048->1024,
LeakyReLU(0.1), Dropout(0.1), FC 1024->out``. The output size depends on what is
regressed (the encoding itself lives in :mod:`fvitgrasp.models.encoding`):

- ``"rect"``: 5 numbers ``(x, y, theta, w, h)`` of one rectangle, normalised;
- ``"rect_cossin"``: 6 numbers ``(x, y, cos 2theta, sin 2theta, w, h)`` -- the angle as a
  point on the circle of period pi, so it has no wrap-around discontinuity;
- ``"polygon"``: 8 numbers, the 4 corners ``(x, y)`` of the grasp polygon;
- ``"rect_cossin_mh"``: several ``rect_cossin`` rectangles and a score for each (see
  :mod:`fvitgrasp.models.encoding`).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from fvitgrasp.models.encoding import HEAD_OUTPUT_DIMS as HEAD_OUT_DIMS  # head_type -> number of outputs

__all__ = ["HEAD_OUT_DIMS", "GraspHead", "head_out_dim"]


def head_out_dim(head_type: str) -> int:
    """Output size of ``head_type``; ``ValueError`` naming the valid types otherwise."""
    try:
        return HEAD_OUT_DIMS[head_type]
    except KeyError:
        raise ValueError(f"unknown head_type {head_type!r}; expected one of {sorted(HEAD_OUT_DIMS)}") from None


class GraspHead(nn.Module):
    """MLP ``in_dim -> hidden... -> out_dim`` with LeakyReLU(``negative_slope``) and Dropout.

    Args:
        in_dim: size of the pooled backbone feature (768 for LITv2-S, 2048 for ResNet-50).
        head_type: ``"rect"`` (5), ``"rect_cossin"`` (6), ``"polygon"`` (8) or
            ``"rect_cossin_mh"`` (``HYPOTHESES`` x 7).
        hidden: hidden layer sizes; the paper uses ``(2048, 1024)``.
        dropout: dropout after each hidden activation (paper: 0.1).
        negative_slope: LeakyReLU slope (paper: 0.1).
    """

    def __init__(
        self,
        in_dim: int,
        head_type: str = "rect",
        hidden: Sequence[int] = (2048, 1024),
        dropout: float = 0.1,
        negative_slope: float = 0.1,
    ):
        super().__init__()
        self.in_dim = in_dim
        self.head_type = head_type
        self.out_dim = head_out_dim(head_type)
        layers: list[nn.Module] = []
        prev = in_dim
        for width in hidden:
            layers += [nn.Linear(prev, width), nn.LeakyReLU(negative_slope), nn.Dropout(dropout)]
            prev = width
        layers.append(nn.Linear(prev, self.out_dim))
        self.mlp = nn.Sequential(*layers)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """``(B, in_dim)`` (or ``(B, ...)`` flattened to it) -> ``(B, out_dim)``."""
        return self.mlp(feature.flatten(1))
