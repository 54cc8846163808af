"""LITv2 backbone (Pan et al., "Fast Vision Transformers with HiLo Attention", NeurIPS 2022).

A from-scratch PyTorch implementation, faithful to the official classification model
(github.com/ziplab/LITv2, ``classification/models``), read top to bottom like timm's
``pvt_v2.py``: small modules first, then the model, then the one function that knows the
official checkpoint's names (:func:`checkpoint_filter_fn`), then named configurations.

Architecture (LITv2-S numbers in brackets)::

    image (B,3,H,W) -> PatchEmbed: 4x4 conv stride 4 + LayerNorm           [96 ch, H/4]
      stage 1: ConvFFN blocks      (x + ConvFFN(LN(x)))            x2      [96]
      DTM: 2x2 stride-2 deformable conv + BatchNorm + GELU                 [192, H/8]
      stage 2: ConvFFN blocks                                      x2      [192]
      DTM                                                                  [384, H/16]
      stage 3: HiLo blocks (x + HiLo(LN(x)); x + ConvFFN(LN(x)))   x6      [384], s=2
      DTM                                                                  [768, H/32]
      stage 4: HiLo blocks, s=1 (= plain global multi-head attention) x2   [768]
    -> LayerNorm -> global average pool -> (B, 768) feature  [-> Linear head for ImageNet]

ConvFFN = fc1 -> 3x3 depthwise conv -> GELU -> fc2. There is no position embedding (the
depthwise conv supplies positional information).

HiLo attention splits the heads of one layer: ``int(num_heads * alpha)`` heads form the
**Lo-Fi** branch (every query attends to keys/values average-pooled over ``s x s``
windows: global, low-frequency), the other heads form the **Hi-Fi** branch (plain
self-attention inside each non-overlapping ``s x s`` window: local, high-frequency).
The two outputs are concatenated Hi-Fi first along channels. ``s = 1`` turns the layer
into standard multi-head self-attention with all heads on the Lo-Fi projections
(the official convention, so the checkpoint names match).

Differences from the official classification code, all of which leave the function of an
official checkpoint unchanged:

- Feature maps travel as ``(B, H, W, C)`` ("channels last") instead of ``(B, N, C)`` with
  the side length recomputed as ``sqrt(N)``; hence any input whose sides are multiples of
  32 works, square or not. When a feature map is not a multiple of the window size ``s``
  (e.g. ``s=4`` at 224x224), it is zero-padded at the bottom/right before HiLo and cropped
  after, as the official *detection* backbone does. An input whose side is not a
  multiple of 32 is refused with a ``ValueError`` (the stride-2 token merging would
  otherwise silently drop the last row/column); resize or pad images before calling.
- Attention uses ``torch.nn.functional.scaled_dot_product_attention`` (same maths as
  ``softmax(q k^T * scale) v``, with the official scale ``head_dim ** -0.5``).
- The deformable convolution of Deformable Token Merging is computed by
  ``torchvision.ops.deform_conv2d`` (same offset layout as the official
  ``DeformConv2dPack``: channel ``2k`` is the y offset and ``2k+1`` the x offset of kernel
  tap ``k = row * 2 + col``; bilinear sampling with zeros outside the map). An exact
  alternative for this 2x2 / stride-2 / no-padding case -- bilinear gather + one matmul,
  cheap on CPU, exportable and compilable -- is selected with ``deform_impl="gather"``
  (see :mod:`fvitgrasp.models.fast`); tests keep both within 1e-4 of each other.
  Under autocast the offset prediction and sampling always run in float32: torchvision
  has no bfloat16 CPU kernel, and bf16 sample positions would be off by ~0.1-0.5 px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import deform_conv2d

__all__ = [
    "LITv2Config",
    "PatchEmbed",
    "DWConv",
    "ConvFFN",
    "HiLo",
    "ConvFFNBlock",
    "HiLoBlock",
    "DeformConv2dPack",
    "DeformableTokenMerging",
    "LITLayer",
    "LITv2",
    "checkpoint_filter_fn",
    "load_official_backbone",
    "LITV2_CONFIGS",
    "litv2_s",
    "litv2_m",
    "litv2_b",
    "INPUT_MULTIPLE",
]

#: Input sides must be multiples of this: patch size 4 times three stride-2 merges.
INPUT_MULTIPLE = 32


# --------------------------------------------------------------------------------------
# Small modules
# --------------------------------------------------------------------------------------


class PatchEmbed(nn.Module):
    """Non-overlapping ``patch_size`` conv + LayerNorm: image -> ``(B, H/4, W/4, C)``."""

    def __init__(self, patch_size: int = 4, in_chans: int = 3, embed_dim: int = 96):
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=patch_size)
        self.norm = nn.LayerNorm(embed_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.proj(x).permute(0, 2, 3, 1)  # B, H/4, W/4, C
        return self.norm(x)


class DWConv(nn.Module):
    """3x3 depthwise conv on a ``(B, H, W, C)`` map (official name: ``mlp.dwconv.dwconv``).

    ``impl="conv"`` (default) calls the conv kernel; ``impl="shifted"`` computes the same
    sum as nine shifted multiply-adds on the channels-last map -- slower in eager mode,
    but ``torch.compile`` fuses it with the bias and the following GELU into one pass
    vectorised over channels (used by the compiled fast paths, see ``models.fast``).
    """

    def __init__(self, dim: int):
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, bias=True, groups=dim)
        self.impl = "conv"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.impl == "shifted":
            return dwconv3x3_shifted(x, self.dwconv.weight, self.dwconv.bias)
        # permute gives an NCHW view with channels-last strides; the CPU/GPU conv kernels
        # take that layout directly and hand back channels-last, so no copies here.
        return self.dwconv(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)


def dwconv3x3_shifted(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """Depthwise 3x3, stride 1, zero padding 1 on ``(B, H, W, C)``; ``weight`` ``(C, 1, 3, 3)``."""
    B, H, W, C = x.shape
    xp = F.pad(x, (0, 0, 1, 1, 1, 1))
    w = weight.reshape(C, 9)
    out = bias
    for ky in range(3):
        for kx in range(3):
            out = out + xp[:, ky : ky + H, kx : kx + W, :] * w[:, 3 * ky + kx]
    return out


class ConvFFN(nn.Module):
    """fc1 -> 3x3 depthwise conv -> GELU -> fc2 (the official ``DWMlp``)."""

    def __init__(self, dim: int, hidden_dim: int, drop: float = 0.0):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.dwconv = DWConv(hidden_dim)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_dim, dim)
        self.drop = nn.Dropout(drop)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.act(self.dwconv(self.fc1(x)))
        x = self.fc2(self.drop(x))
        return self.drop(x)


class HiLo(nn.Module):
    """HiLo attention on a ``(B, H, W, C)`` map.

    Args:
        dim: channels C.
        num_heads: total heads; ``head_dim = dim // num_heads``.
        window_size: ``s``. Hi-Fi attends inside ``s x s`` windows, Lo-Fi attends to keys
            average-pooled over ``s x s``; ``s == 1`` means one global attention with all
            heads (parameters then exist only for the Lo-Fi branch, as officially).
        alpha: share of heads given to Lo-Fi (``int(num_heads * alpha)``).
        qkv_bias: bias on the q/kv/qkv projections (official LITv2: True).
        qk_scale: attention scale; default ``head_dim ** -0.5``.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        window_size: int = 2,
        alpha: float = 0.9,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
    ):
        super().__init__()
        if dim % num_heads != 0:
            raise ValueError(f"HiLo: dim {dim} is not divisible by num_heads {num_heads}")
        if window_size < 1:
            raise ValueError(f"HiLo: window_size must be >= 1, got {window_size}")
        head_dim = dim // num_heads
        self.dim = dim
        self.head_dim = head_dim
        self.ws = window_size
        if window_size == 1:
            self.l_heads, self.h_heads = num_heads, 0
        else:
            self.l_heads = int(num_heads * alpha)
            self.h_heads = num_heads - self.l_heads
        self.l_dim = self.l_heads * head_dim
        self.h_dim = self.h_heads * head_dim
        self.scale = qk_scale or head_dim**-0.5

        if self.l_heads > 0:
            self.l_q = nn.Linear(dim, self.l_dim, bias=qkv_bias)
            self.l_kv = nn.Linear(dim, self.l_dim * 2, bias=qkv_bias)
            self.l_proj = nn.Linear(self.l_dim, self.l_dim)
        if self.h_heads > 0:
            self.h_qkv = nn.Linear(dim, self.h_dim * 3, bias=qkv_bias)
            self.h_proj = nn.Linear(self.h_dim, self.h_dim)

    def hifi(self, x: torch.Tensor) -> torch.Tensor:
        """Self-attention inside non-overlapping ``s x s`` windows; H, W multiples of s."""
        B, H, W, C = x.shape
        s, nh, hd = self.ws, self.h_heads, self.head_dim
        hg, wg = H // s, W // s
        # channels of h_qkv are ordered (q|k|v, head, head_dim), as officially.
        qkv = self.h_qkv(x).reshape(B, hg, s, wg, s, 3, nh, hd)
        # 4-D (B * groups, heads, s*s, hd) so SDPA takes its fused kernel, not the math path
        qkv = qkv.permute(5, 0, 1, 3, 6, 2, 4, 7).reshape(3, B * hg * wg, nh, s * s, hd)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], scale=self.scale)
        # (B, groups, heads, s*s, hd) -> (B, H, W, heads*hd)
        out = out.reshape(B, hg, wg, nh, s, s, hd).permute(0, 1, 4, 2, 5, 3, 6)
        return self.h_proj(out.reshape(B, H, W, self.h_dim))

    def lofi(self, x: torch.Tensor) -> torch.Tensor:
        """Every query attends to keys/values average-pooled over ``s x s`` windows."""
        B, H, W, C = x.shape
        nh, hd, s = self.l_heads, self.head_dim, self.ws
        q = self.l_q(x).reshape(B, H * W, nh, hd).transpose(1, 2)
        if s > 1:
            pooled = x.reshape(B, H // s, s, W // s, s, C).mean(dim=(2, 4))
        else:
            pooled = x
        kv = self.l_kv(pooled).reshape(B, -1, 2, nh, hd).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1], scale=self.scale)
        out = out.transpose(1, 2).reshape(B, H, W, self.l_dim)
        return self.l_proj(out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, H, W, C = x.shape
        pad_b = (self.ws - H % self.ws) % self.ws
        pad_r = (self.ws - W % self.ws) % self.ws
        if pad_b or pad_r:  # official detection backbone: zero-pad bottom/right, crop after
            x = F.pad(x, (0, 0, 0, pad_r, 0, pad_b))
        if self.h_heads == 0:
            out = self.lofi(x)
        elif self.l_heads == 0:
            out = self.hifi(x)
        else:
            out = torch.cat((self.hifi(x), self.lofi(x)), dim=-1)
        if pad_b or pad_r:
            out = out[:, :H, :W, :]
        return out


class DropPath(nn.Module):
    """Stochastic depth: drop the residual branch per sample with probability ``p`` (training)."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep

    def extra_repr(self) -> str:
        return f"p={self.p}"


class ConvFFNBlock(nn.Module):
    """Stage 1-2 block: ``x + ConvFFN(LN(x))`` (no attention; official name ``norm2``/``mlp``)."""

    def __init__(self, dim: int, mlp_ratio: float = 4.0, drop: float = 0.0, drop_path: float = 0.0):
        super().__init__()
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = ConvFFN(dim, int(dim * mlp_ratio), drop)
        self.drop_path = DropPath(drop_path)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.drop_path(self.mlp(self.norm2(x)))


class HiLoBlock(nn.Module):
    """Stage 3-4 block: ``x + HiLo(LN(x))`` then ``x + ConvFFN(LN(x))``."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        window_size: int,
        alpha: float,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
        drop: float = 0.0,
        drop_path: float = 0.0,
    ):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = HiLo(dim, num_heads, window_size, alpha, qkv_bias, qk_scale)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = ConvFFN(dim, int(dim * mlp_ratio), drop)
        self.drop_path = DropPath(drop_path)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.drop_path(self.attn(self.norm1(x)))
        return x + self.drop_path(self.mlp(self.norm2(x)))


def deform_conv2x2s2_gather(
    x: torch.Tensor, offset: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None
) -> torch.Tensor:
    """Exact 2x2 / stride-2 / padding-0 deformable conv as bilinear gather + one matmul.

    Same result as ``torchvision.ops.deform_conv2d(x, offset, weight, bias, stride=2)``
    (one offset group, no mask), computed differently: kernel tap ``k = 2a + b`` of
    output pixel (i, j) samples ``x`` at ``(2i + a + dy_k, 2j + b + dx_k)`` (offset
    channels ``2k`` = dy, ``2k+1`` = dx) bilinearly, each of the four neighbours
    contributing only if inside the map (torchvision's rule, zeros outside). The
    ``B*Ho*Wo*4`` samples are rows gathered from the channels-last map, so the taps land
    side by side and are contracted with the weight in one ``(4C -> O)`` matmul.
    Sample positions and bilinear weights are computed in ``offset``'s dtype (float32 in
    every fast path: a bf16 position on a 56-pixel map would be off by up to 0.25 px);
    the gathered values and the matmul use ``x``'s dtype.

    Args:
        x: ``(B, H, W, C)`` channels-last input, H and W even.
        offset: ``(B, 8, H/2, W/2)`` from the offset conv.
        weight: ``(O, C, 2, 2)``; bias ``(O,)`` or None.

    Returns:
        ``(B, H/2, W/2, O)``.
    """
    B, H, W, C = x.shape
    Ho, Wo = H // 2, W // 2
    pdt = offset.dtype
    off = offset.reshape(B, 4, 2, Ho, Wo).permute(0, 3, 4, 1, 2)  # B, Ho, Wo, tap, (dy|dx)
    tap_y = torch.tensor([0.0, 0.0, 1.0, 1.0], device=x.device, dtype=pdt)
    tap_x = torch.tensor([0.0, 1.0, 0.0, 1.0], device=x.device, dtype=pdt)
    base_y = torch.arange(Ho, device=x.device, dtype=pdt).mul(2).view(Ho, 1, 1) + tap_y
    base_x = torch.arange(Wo, device=x.device, dtype=pdt).mul(2).view(1, Wo, 1) + tap_x
    py = base_y + off[..., 0]  # B, Ho, Wo, 4
    px = base_x + off[..., 1]
    y0f, x0f = torch.floor(py), torch.floor(px)
    ly, lx = py - y0f, px - x0f
    y0, x0 = y0f.long(), x0f.long()
    flat = x.reshape(B, H * W, C)
    out = None
    for dy, dx, wgt in (
        (0, 0, (1 - ly) * (1 - lx)),
        (0, 1, (1 - ly) * lx),
        (1, 0, ly * (1 - lx)),
        (1, 1, ly * lx),
    ):
        yy, xx = y0 + dy, x0 + dx
        inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
        idx = (yy.clamp(0, H - 1) * W + xx.clamp(0, W - 1)).reshape(B, Ho * Wo * 4, 1)
        rows = torch.gather(flat, 1, idx.expand(B, Ho * Wo * 4, C))
        term = rows * (wgt * inside).reshape(B, Ho * Wo * 4, 1).to(x.dtype)
        out = term if out is None else out + term
    cols = out.reshape(B, Ho, Wo, 4 * C)  # (tap, channel) order
    w2 = weight.reshape(weight.shape[0], C, 4).transpose(1, 2).reshape(weight.shape[0], 4 * C)
    return F.linear(cols, w2, bias)


class DeformConv2dPack(nn.Module):
    """Deformable conv whose offsets come from its own zero-initialised conv (official names).

    Parameters ``weight``, ``bias`` and ``conv_offset`` as in the official
    ``mm_modules/DCN`` ``DeformConv2dPack``; only the configuration LITv2 uses is built
    here (one offset group, no modulation mask). ``impl`` chooses how the convolution is
    computed: ``"torchvision"`` (``torchvision.ops.deform_conv2d``, the reference) or
    ``"gather"`` (:func:`deform_conv2x2s2_gather`, only for kernel 2 / stride 2 / pad 0).
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 2, stride: int = 2, padding: int = 0):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.empty(out_channels))
        self.conv_offset = nn.Conv2d(
            in_channels, 2 * kernel_size * kernel_size, kernel_size, stride, padding, bias=True
        )
        self.impl = "torchvision"
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        bound = 1.0 / math.sqrt(self.in_channels * self.kernel_size**2)
        nn.init.uniform_(self.bias, -bound, bound)
        nn.init.zeros_(self.conv_offset.weight)  # start as a plain strided conv
        nn.init.zeros_(self.conv_offset.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, H, W, C)`` (channels last) -> ``(B, H/2, W/2, O)``.

        The offset conv runs in its own weights' dtype, the rest in ``self.weight``'s
        (both float32 unless :mod:`fvitgrasp.models.fast` cast the sampling to bf16).
        """
        nchw = x.permute(0, 3, 1, 2)
        offset = self.conv_offset(nchw.to(self.conv_offset.weight.dtype))
        if self.impl == "gather":
            return deform_conv2x2s2_gather(x.to(self.weight.dtype), offset, self.weight, self.bias)
        x = nchw.to(self.weight.dtype)
        offset = offset.to(self.weight.dtype)
        out = deform_conv2d(
            x.contiguous(), offset.contiguous(), self.weight, self.bias,
            stride=self.stride, padding=self.padding,
        )
        return out.permute(0, 2, 3, 1)

    def extra_repr(self) -> str:
        return (
            f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
            f"stride={self.stride}, padding={self.padding}, impl={self.impl!r}"
        )


class DeformableTokenMerging(nn.Module):
    """DTM: deformable 2x2 stride-2 conv -> BatchNorm -> GELU; halves H, W, doubles C."""

    def __init__(self, dim: int, out_dim: int | None = None):
        super().__init__()
        out_dim = out_dim or 2 * dim
        self.dconv = DeformConv2dPack(dim, out_dim, kernel_size=2, stride=2, padding=0)
        self.norm_layer = nn.BatchNorm2d(out_dim)
        self.act_layer = nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, H, W, C)`` -> ``(B, H/2, W/2, 2C)``, in the dtype of the input."""
        in_dtype = x.dtype
        with torch.autocast(device_type=x.device.type, enabled=False):
            # Outside autocast: the offset conv and sample positions run in float32
            # (also in a bf16 model made by models.fast, which keeps conv_offset
            # float32), see the module docstring; the result returns in the input dtype.
            x = self.dconv(x)
            x = self.act_layer(self._norm(x))
        return x.to(in_dtype)

    def _norm(self, x: torch.Tensor) -> torch.Tensor:
        # BatchNorm over channels of a channels-last map: apply it on the last dim.
        bn = self.norm_layer
        if isinstance(bn, nn.Identity):  # folded into dconv (see models.fast)
            return x
        return bn(x.permute(0, 3, 1, 2).to(bn.weight.dtype)).permute(0, 2, 3, 1)


class LITLayer(nn.Module):
    """One stage: ``depth`` blocks then an optional DTM (official name ``layers.i``)."""

    def __init__(
        self,
        dim: int,
        depth: int,
        num_heads: int,
        local_ws: int,
        alpha: float,
        mlp_ratio: float = 4.0,
        qkv_bias: bool = True,
        qk_scale: float | None = None,
        drop: float = 0.0,
        drop_path: Sequence[float] = (),
        downsample: bool = True,
    ):
        super().__init__()
        drop_path = list(drop_path) or [0.0] * depth
        if local_ws == 0:  # official has_msa = 0: ConvFFN only
            blocks = [ConvFFNBlock(dim, mlp_ratio, drop, drop_path[i]) for i in range(depth)]
        else:
            blocks = [
                HiLoBlock(dim, num_heads, local_ws, alpha, mlp_ratio, qkv_bias, qk_scale, drop, drop_path[i])
                for i in range(depth)
            ]
        self.blocks = nn.ModuleList(blocks)
        self.downsample = DeformableTokenMerging(dim, 2 * dim) if downsample else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for blk in self.blocks:
            x = blk(x)
        if self.downsample is not None:
            x = self.downsample(x)
        return x


# --------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LITv2Config:
    """Settings of a LITv2 backbone (official names: EMBED_DIM, DEPTHS, NUM_HEADS, ALPHA, LOCAL_WS)."""

    embed_dim: int = 96
    depths: tuple[int, ...] = (2, 2, 6, 2)
    num_heads: tuple[int, ...] = (3, 6, 12, 24)
    alpha: float = 0.9
    local_ws: tuple[int, ...] = (0, 0, 2, 1)
    mlp_ratio: float = 4.0
    qkv_bias: bool = True
    in_chans: int = 3
    patch_size: int = 4
    drop_rate: float = 0.0
    drop_path_rate: float = 0.0
    num_classes: int = 0  # 0: no head, forward returns the pooled feature

    def __post_init__(self) -> None:
        n = len(self.depths)
        if not (len(self.num_heads) == len(self.local_ws) == n):
            raise ValueError(
                f"LITv2Config: depths, num_heads and local_ws need one entry per stage, got "
                f"{len(self.depths)}, {len(self.num_heads)}, {len(self.local_ws)}"
            )
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"LITv2Config: alpha must be in [0, 1], got {self.alpha}")


class LITv2(nn.Module):
    """The LITv2 backbone; ``forward_features`` gives the pooled ``(B, num_features)`` vector.

    ``forward`` applies the ImageNet classification ``head`` when ``num_classes > 0``
    (kept for reproducing official logits) and is otherwise ``forward_features``.
    """

    def __init__(self, cfg: LITv2Config | None = None, **kwargs: Any):
        super().__init__()
        if cfg is None:
            cfg = LITv2Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()})
        elif kwargs:
            raise TypeError("LITv2: pass either a LITv2Config or keyword settings, not both")
        self.cfg = cfg
        n = len(cfg.depths)
        self.num_features = cfg.embed_dim * 2 ** (n - 1)
        self.input_multiple = cfg.patch_size * 2 ** (n - 1)
        self.patch_embed = PatchEmbed(cfg.patch_size, cfg.in_chans, cfg.embed_dim)
        dpr = torch.linspace(0, cfg.drop_path_rate, sum(cfg.depths)).tolist()
        self.layers = nn.ModuleList()
        for i in range(n):
            start = sum(cfg.depths[:i])
            self.layers.append(
                LITLayer(
                    dim=cfg.embed_dim * 2**i,
                    depth=cfg.depths[i],
                    num_heads=cfg.num_heads[i],
                    local_ws=cfg.local_ws[i],
                    alpha=cfg.alpha,
                    mlp_ratio=cfg.mlp_ratio,
                    qkv_bias=cfg.qkv_bias,
                    drop=cfg.drop_rate,
                    drop_path=dpr[start : start + cfg.depths[i]],
                    downsample=i < n - 1,
                )
            )
        self.norm = nn.LayerNorm(self.num_features)
        self.head = nn.Linear(self.num_features, cfg.num_classes) if cfg.num_classes > 0 else nn.Identity()
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(m: nn.Module) -> None:
        """Official init: trunc-normal(0.02) linears, unit LayerNorms, He-normal depthwise convs."""
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, DWConv):
            conv = m.dwconv
            fan_out = conv.kernel_size[0] * conv.kernel_size[1] * conv.out_channels // conv.groups
            nn.init.normal_(conv.weight, 0.0, math.sqrt(2.0 / fan_out))
            nn.init.zeros_(conv.bias)

    def check_input(self, x: torch.Tensor) -> None:
        """Raise ``ValueError`` naming what is wrong with an input batch (before any compute)."""
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"LITv2 expects a torch.Tensor, got {type(x).__name__}")
        if x.ndim != 4:
            raise ValueError(f"LITv2 expects a (B, C, H, W) batch, got shape {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(
                f"LITv2 expects a floating-point, ImageNet-normalised image batch, got dtype {x.dtype} "
                "(convert uint8 images with the preprocessing of fvitgrasp.inference first)"
            )
        if x.shape[1] != self.cfg.in_chans:
            raise ValueError(
                f"LITv2 expects {self.cfg.in_chans} input channels, got {x.shape[1]} (shape {tuple(x.shape)})"
            )
        H, W = x.shape[-2:]
        m = self.input_multiple
        if H % m or W % m or H == 0 or W == 0:
            raise ValueError(
                f"LITv2 input height and width must be positive multiples of {m}, got {H}x{W}; "
                f"resize or pad the image (e.g. to {max(m, round(H / m) * m)}x{max(m, round(W / m) * m)})"
            )

    def forward_map(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` -> the final feature map ``(B, H/32, W/32, num_features)``
        (channels last, after the final LayerNorm)."""
        self.check_input(x)
        x = self.patch_embed(x)
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` -> pooled ``(B, num_features)`` (final LayerNorm, then mean)."""
        return self.forward_map(x).mean(dim=(1, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.forward_features(x))


# --------------------------------------------------------------------------------------
# Official weights
# --------------------------------------------------------------------------------------


def checkpoint_filter_fn(state_dict: Mapping[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """Map an official LITv2 ``state_dict`` onto ``model`` -- the only code that knows its names.

    The official names are this module's names, so the map is the identity except that:
    a ``{"model": sd}`` wrapper and a ``module.`` (DataParallel) prefix are removed, and
    the ImageNet ``head.*`` is dropped when ``model`` has no classification head of the
    same shape (the grasp models put their own head elsewhere). ``model`` may be a
    :class:`LITv2` or anything with a ``backbone`` attribute that is one.
    """
    if "model" in state_dict and isinstance(state_dict["model"], Mapping):
        state_dict = state_dict["model"]
    backbone = getattr(model, "backbone", model)
    own = backbone.state_dict()
    out: dict[str, torch.Tensor] = {}
    for key, value in state_dict.items():
        if key.startswith("module."):
            key = key[len("module.") :]
        if key.startswith("head."):
            if key in own and own[key].shape == value.shape:
                out[key] = value
            continue
        out[key] = value
    return out


def load_official_backbone(model: nn.Module, path: str | Path) -> nn.Module:
    """Load an official LITv2 checkpoint (``{"model": state_dict}``) into ``model``'s backbone.

    Strict: every backbone key must be present with the same shape (the ImageNet head is
    the only thing left out). Raises ``FileNotFoundError`` / ``ValueError`` naming the file
    and the missing, unexpected or mis-shaped keys. Returns the backbone.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"official LITv2 checkpoint not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle errors, truncated files, non-weights content
        raise ValueError(f"{path}: cannot be read as a weights-only torch checkpoint ({exc})") from exc
    if not isinstance(raw, Mapping):
        raise ValueError(f"{path}: expected a dict with a 'model' state_dict, found {type(raw).__name__}")
    backbone = getattr(model, "backbone", model)
    sd = checkpoint_filter_fn(raw, backbone)
    own = backbone.state_dict()
    missing = sorted(k for k in own if k not in sd and not (k.startswith("head.") and isinstance(backbone.head, nn.Identity)))
    unexpected = sorted(k for k in sd if k not in own)
    wrong = sorted(
        f"{k}: checkpoint {tuple(sd[k].shape)} vs model {tuple(own[k].shape)}"
        for k in sd
        if k in own and tuple(sd[k].shape) != tuple(own[k].shape)
    )
    if missing or unexpected or wrong:
        raise ValueError(
            f"{path}: does not match the model configuration; "
            + _key_report(missing, unexpected, wrong)
        )
    backbone.load_state_dict(sd, strict=True)
    return backbone


def _key_report(missing: Sequence[str], unexpected: Sequence[str], wrong: Sequence[str], limit: int = 8) -> str:
    """One-line summary of key differences, listing at most ``limit`` names per kind."""

    def part(name: str, keys: Sequence[str]) -> str | None:
        if not keys:
            return None
        shown = ", ".join(keys[:limit]) + (f", ... ({len(keys) - limit} more)" if len(keys) > limit else "")
        return f"{len(keys)} {name} [{shown}]"

    return "; ".join(p for p in (part("missing keys", missing), part("unexpected keys", unexpected), part("shape mismatches", wrong)) if p)


# --------------------------------------------------------------------------------------
# Named configurations (official numbers, classification/configs/litv2-*.yaml)
# --------------------------------------------------------------------------------------

LITV2_CONFIGS: dict[str, LITv2Config] = {
    "litv2_s": LITv2Config(embed_dim=96, depths=(2, 2, 6, 2), num_heads=(3, 6, 12, 24), alpha=0.9, local_ws=(0, 0, 2, 1)),
    "litv2_m": LITv2Config(embed_dim=96, depths=(2, 2, 18, 2), num_heads=(3, 6, 12, 24), alpha=0.9, local_ws=(0, 0, 2, 1)),
    "litv2_b": LITv2Config(embed_dim=128, depths=(2, 2, 18, 2), num_heads=(4, 8, 16, 32), alpha=0.9, local_ws=(0, 0, 2, 1)),
}
"""Official drop-path rates for ImageNet training were 0.2 / 0.3 / 0.5 (S / M / B)."""


def _build(name: str, **overrides: Any) -> LITv2:
    return LITv2(replace(LITV2_CONFIGS[name], **overrides))


def litv2_s(**overrides: Any) -> LITv2:
    """LITv2-S: 96-192-384-768, depths 2-2-6-2, heads 3-6-12-24, alpha 0.9, windows 0-0-2-1."""
    return _build("litv2_s", **overrides)


def litv2_m(**overrides: Any) -> LITv2:
    """LITv2-M: as S with 18 blocks in stage 3."""
    return _build("litv2_m", **overrides)


def litv2_b(**overrides: Any) -> LITv2:
    """LITv2-B: 128-256-512-1024, depths 2-2-18-2, heads 4-8-16-32."""
    return _build("litv2_b", **overrides)
