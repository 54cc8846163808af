"""Counting parameters and multiply-accumulates of a model.

Convention (the paper's, and the LITv2 / Swin / fvcore tables'): "GFLOPs" means
**giga multiply-accumulates** (GMACs) of one forward pass at batch 1.
``torch.utils.flop_counter.FlopCounterMode`` counts a MAC as two FLOPs, so its total is
halved here. It knows matmuls, convolutions and scaled-dot-product attention; the
torchvision deformable convolution is added through a custom formula (the same MACs
as a dense conv of that shape; the bilinear sampling is not counted, as in the official
counter). Element-wise ops (norms, GELU, softmax) are not counted, which is also the
usual convention.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["count_params", "count_gmacs"]


def count_params(model: nn.Module) -> int:
    """Number of parameters (buffers such as BatchNorm statistics excluded)."""
    return sum(p.numel() for p in model.parameters())


def _deform_conv2d_flops(input_shape, weight_shape, offset_shape, mask_shape, bias_shape, *args, out_shape=None, **kwargs) -> int:
    # torchvision::deform_conv2d(input, weight, offset, mask, bias, stride_h, stride_w, ...)
    b = input_shape[0]
    out_c, in_per_group, kh, kw = weight_shape
    ho, wo = offset_shape[2], offset_shape[3]
    return 2 * b * out_c * ho * wo * in_per_group * kh * kw


def _sdpa_cpu_flops(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    # aten._scaled_dot_product_flash_attention_for_cpu: q @ k^T and attn @ v.
    from torch.utils.flop_counter import sdpa_flop_count

    return sdpa_flop_count(query_shape, key_shape, value_shape)


def _custom_mapping() -> dict:
    """Formulas FlopCounterMode lacks, keyed by op packet; it applies shape_wrapper itself."""
    mapping = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_cpu_flops}
    try:
        import torchvision  # noqa: F401  (registers torch.ops.torchvision)

        mapping[torch.ops.torchvision.deform_conv2d] = _deform_conv2d_flops
    except (ImportError, AttributeError):  # torchvision missing: deformable conv uncounted
        pass
    return mapping


def count_gmacs(model: nn.Module, img_size: tuple[int, int] = (224, 224), in_chans: int = 3) -> float:
    """GMACs ("GFLOPs" in the paper's convention) of one batch-1 forward in eval mode."""
    from torch.utils.flop_counter import FlopCounterMode

    was_training = model.training
    model.eval()
    try:
        param = next(model.parameters())
        x = torch.zeros(1, in_chans, *img_size, dtype=param.dtype, device=param.device)
        counter = FlopCounterMode(display=False, custom_mapping=_custom_mapping())
        with torch.no_grad(), counter:
            model(x)
        return counter.get_total_flops() / 2 / 1e9
    finally:
        model.train(was_training)
