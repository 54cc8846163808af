"""Fast inference variants stay numerically tied to the faithful model."""

from __future__ import annotations

import pytest
import torch

from fvitgrasp.models import create_model
from fvitgrasp.models.fast import fold_conv_batchnorm, optimize_for_inference
from fvitgrasp.models.litv2 import DeformableTokenMerging


def _trained_looking(model: torch.nn.Module) -> torch.nn.Module:
    """Non-trivial BatchNorm statistics and deformable offsets, as after training."""
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.2)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.weight.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.bias.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            if isinstance(m, DeformableTokenMerging):
                w = m.dconv.conv_offset.weight
                w.copy_(torch.randn(w.shape, generator=g) * 0.02)
                m.dconv.conv_offset.bias.copy_(torch.randn(8, generator=g) * 0.5)
    return model.eval()


def test_fast_fp32_matches_faithful_litv2():
    model = _trained_looking(create_model("fvit_grasp_tiny", head_type="polygon"))
    fast = optimize_for_inference(model)
    assert all(isinstance(m.norm_layer, torch.nn.Identity) for m in fast.modules() if isinstance(m, DeformableTokenMerging))
    assert not any(isinstance(m.norm_layer, torch.nn.Identity) for m in model.modules() if isinstance(m, DeformableTokenMerging))
    x = torch.randn(3, 3, 64, 96, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref, out = model(x), fast(x)
    assert (ref[0] - ref[1]).abs().max() > 1e-3  # the check can fail
    assert (out - ref).abs().max() <= 1e-4


def test_shifted_depthwise_conv_matches_conv():
    from fvitgrasp.models.litv2 import dwconv3x3_shifted

    g = torch.Generator().manual_seed(6)
    conv = torch.nn.Conv2d(8, 8, 3, 1, 1, groups=8)
    x = torch.randn(2, 5, 7, 8, generator=g)  # (B, H, W, C), odd sizes
    ref = conv(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)
    torch.testing.assert_close(dwconv3x3_shifted(x, conv.weight, conv.bias), ref, atol=1e-5, rtol=1e-5)
    model = _trained_looking(create_model("fvit_grasp_tiny"))
    fast = optimize_for_inference(model, dwconv_impl="shifted")
    x = torch.randn(2, 3, 64, 64, generator=g)
    with torch.no_grad():
        assert (fast(x) - model(x)).abs().max() <= 1e-4
    with pytest.raises(ValueError, match="dwconv_impl"):
        optimize_for_inference(model, dwconv_impl="fft")


@pytest.mark.parametrize("impl", ["gather", "torchvision"])
def test_fast_bf16_deviation_is_small_and_offsets_stay_fp32(impl):
    model = _trained_looking(create_model("fvit_grasp_tiny"))
    fast = optimize_for_inference(model, dtype=torch.bfloat16, deform_impl=impl)
    dtms = [m for m in fast.modules() if isinstance(m, DeformableTokenMerging)]
    assert dtms and all(m.dconv.conv_offset.weight.dtype == torch.float32 for m in dtms)
    merge_dtype = torch.bfloat16 if impl == "gather" else torch.float32
    assert all(m.dconv.weight.dtype == merge_dtype for m in dtms)
    assert fast.inner.head.mlp[0].weight.dtype == torch.bfloat16
    x = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        ref, out = model(x), fast(x)
    dev = (out.float() - ref).abs().max().item()
    assert 0 < dev < 0.05 * ref.abs().max().item()


def test_resnet50_conv_bn_folding_is_exact():
    model = _trained_looking(create_model("resnet50"))
    fast = optimize_for_inference(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    x = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        assert (fast(x) - model(x)).abs().max() <= 1e-4
    assert fold_conv_batchnorm(torch.nn.Sequential(torch.nn.Linear(2, 2))) == 0


def test_original_model_is_untouched():
    model = create_model("fvit_grasp_tiny")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    optimize_for_inference(model, dtype=torch.bfloat16)
    after = model.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)


def test_onnx_export_of_fast_path_matches():
    from fvitgrasp.benchmark.backends import prepare_backend

    model = _trained_looking(create_model("fvit_grasp_tiny"))
    x = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(4))
    prepared = prepare_backend(model, "onnxruntime", "fp32", torch.device("cpu"), x, threads=1)
    with torch.no_grad():
        assert (prepared.fn(x) - model(x)).abs().max() <= 1e-4


@pytest.mark.slow
def test_torch_compile_of_fast_path_matches():
    from fvitgrasp.benchmark.backends import prepare_backend

    model = _trained_looking(create_model("fvit_grasp_tiny"))
    x = torch.randn(1, 3, 64, 64, generator=torch.Generator().manual_seed(5))
    prepared = prepare_backend(model, "compile", "fp32", torch.device("cpu"), x)
    with torch.no_grad():
        assert (prepared.fn(x) - model(x)).abs().max() <= 1e-4
