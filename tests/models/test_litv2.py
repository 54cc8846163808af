"""LITv2 backbone: official weights and logits, official names/shapes, size, semantics, bad input.

The official tiny vector (``litv2_tiny_io.pt``) turns out to be insensitive to its input:
its random offsets push every sample of the last token merging outside the 4x4 map, so
the logits depend only on biases after that point. The test against it is kept (it is
the contract), and ``test_matches_official_semantics_oracle`` adds the check it cannot
make: an independent re-statement of the official (B, N, C) forward -- the reshape /
permute chains of the official HiLo, the transpose-based depthwise conv, torchvision's
deformable conv -- run on the same official weights with offsets scaled down so that
sampling is fractional and in range, on random non-square inputs.
"""

from __future__ import annotations

import json
import math

import pytest
import torch
import torch.nn.functional as F
from torchvision.ops import deform_conv2d

from fvitgrasp.models.litv2 import (
    LITv2,
    checkpoint_filter_fn,
    deform_conv2x2s2_gather,
    litv2_s,
    load_official_backbone,
)


def _tiny_config(io: dict) -> dict:
    cfg = dict(io["config"])
    cfg.pop("img_size")  # any multiple of 32 works; the official model fixed it
    return cfg


@pytest.fixture(scope="module")
def tiny_io(litv2_reference_dir):
    return torch.load(litv2_reference_dir / "litv2_tiny_io.pt", weights_only=True)


@pytest.fixture(scope="module")
def tiny_sd(litv2_reference_dir):
    raw = torch.load(litv2_reference_dir / "litv2_tiny_official.pth", weights_only=True)
    assert set(raw) == {"model"}
    return raw["model"]


def _set_impl(model: torch.nn.Module, impl: str) -> None:
    for m in model.modules():
        if hasattr(m, "impl"):
            m.impl = impl


@pytest.mark.parametrize("impl", ["torchvision", "gather"])
def test_reproduces_official_tiny_logits(tiny_io, tiny_sd, impl):
    model = LITv2(**_tiny_config(tiny_io))
    result = model.load_state_dict(tiny_sd, strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    _set_impl(model, impl)
    model.eval()
    with torch.no_grad():
        logits = model(tiny_io["input"])
    assert logits.shape == tiny_io["logits"].shape
    torch.testing.assert_close(logits, tiny_io["logits"], atol=1e-4, rtol=0)


def test_litv2_s_state_dict_is_official(litv2_reference_dir):
    official = json.loads((litv2_reference_dir / "litv2_s_official_state_dict_shapes.json").read_text())
    assert len(official) == 219
    with_head = {k: list(v.shape) for k, v in litv2_s(num_classes=1000).state_dict().items()}
    assert with_head == official
    # the grasp backbone (no ImageNet head) has exactly the official keys minus head.*
    without_head = {k: list(v.shape) for k, v in litv2_s().state_dict().items()}
    assert without_head == {k: v for k, v in official.items() if not k.startswith("head.")}


def test_litv2_s_size_and_gmacs():
    from fvitgrasp.benchmark.flops import count_gmacs, count_params

    model = litv2_s(num_classes=1000)
    assert count_params(model) / 1e6 == pytest.approx(27.8, abs=0.1)  # paper: 28M / 3.7G
    assert count_gmacs(model, (224, 224)) == pytest.approx(3.7, abs=0.05)
    feat = litv2_s()
    assert feat.num_features == 768
    # GMACs scale with the pixel count (no fixed-size parts): 448 is ~4x 224 plus attention
    assert count_gmacs(feat, (224, 224)) < count_gmacs(feat, (224, 448)) < 2.2 * count_gmacs(feat, (224, 224))


# ---------------------------------------------------------------- official-semantics oracle


def _oracle_forward(sd: dict, cfg: dict, x: torch.Tensor) -> torch.Tensor:
    """The official classification forward in its own (B, N, C) layout, functional form."""

    def lin(t, name):
        return F.linear(t, sd[name + ".weight"], sd[name + ".bias"])

    def ln(t, name):
        return F.layer_norm(t, t.shape[-1:], sd[name + ".weight"], sd[name + ".bias"], 1e-5)

    def dwmlp(t, name, H, W):
        t = lin(t, name + ".fc1")
        B, N, C = t.shape
        t = t.transpose(1, 2).reshape(B, C, H, W)
        t = F.conv2d(t, sd[name + ".dwconv.dwconv.weight"], sd[name + ".dwconv.dwconv.bias"], padding=1, groups=C)
        t = F.gelu(t.flatten(2).transpose(1, 2))
        return lin(t, name + ".fc2")

    def hilo(t, name, H, W, num_heads, ws, alpha):
        B, N, C = t.shape
        hd = C // num_heads
        l_heads = num_heads if ws == 1 else int(num_heads * alpha)
        h_heads = num_heads - l_heads
        scale = hd**-0.5
        t = t.reshape(B, H, W, C)
        pr, pb = (ws - W % ws) % ws, (ws - H % ws) % ws
        t = F.pad(t, (0, 0, 0, pr, 0, pb))
        Hp, Wp = H + pb, W + pr
        outs = []
        if h_heads:
            hg, wg = Hp // ws, Wp // ws
            h_dim = h_heads * hd
            xw = t.reshape(B, hg, ws, wg, ws, C).transpose(2, 3)
            qkv = lin(xw, name + ".h_qkv").reshape(B, hg * wg, -1, 3, h_heads, hd).permute(3, 0, 1, 4, 2, 5)
            attn = ((qkv[0] @ qkv[1].transpose(-2, -1)) * scale).softmax(-1)
            o = (attn @ qkv[2]).transpose(2, 3).reshape(B, hg, wg, ws, ws, h_dim)
            outs.append(lin(o.transpose(2, 3).reshape(B, Hp, Wp, h_dim), name + ".h_proj"))
        if l_heads:
            l_dim = l_heads * hd
            q = lin(t, name + ".l_q").reshape(B, Hp * Wp, l_heads, hd).permute(0, 2, 1, 3)
            src = t
            if ws > 1:
                src = F.avg_pool2d(t.permute(0, 3, 1, 2), ws, ws).reshape(B, C, -1).permute(0, 2, 1)
            kv = lin(src, name + ".l_kv").reshape(B, -1, 2, l_heads, hd).permute(2, 0, 3, 1, 4)
            attn = ((q @ kv[0].transpose(-2, -1)) * scale).softmax(-1)
            o = (attn @ kv[1]).transpose(1, 2).reshape(B, Hp, Wp, l_dim)
            outs.append(lin(o, name + ".l_proj"))
        o = torch.cat(outs, dim=-1)[:, :H, :W, :]
        return o.reshape(B, N, C)

    def dtm(t, name, H, W):
        B, N, C = t.shape
        t = t.reshape(B, H, W, C).permute(0, 3, 1, 2)
        off = F.conv2d(t, sd[name + ".dconv.conv_offset.weight"], sd[name + ".dconv.conv_offset.bias"], stride=2)
        t = deform_conv2d(t, off, sd[name + ".dconv.weight"], sd[name + ".dconv.bias"], stride=2)
        bn = name + ".norm_layer"
        t = F.batch_norm(t, sd[bn + ".running_mean"], sd[bn + ".running_var"], sd[bn + ".weight"], sd[bn + ".bias"], False, 0.0, 1e-5)
        return F.gelu(t).flatten(2).transpose(1, 2)

    t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=4)
    H, W = t.shape[-2:]
    t = ln(t.flatten(2).transpose(1, 2), "patch_embed.norm")
    for i, depth in enumerate(cfg["depths"]):
        for j in range(depth):
            p = f"layers.{i}.blocks.{j}"
            if cfg["local_ws"][i] != 0:
                t = t + hilo(ln(t, p + ".norm1"), p + ".attn", H, W, cfg["num_heads"][i], cfg["local_ws"][i], cfg["alpha"])
            t = t + dwmlp(ln(t, p + ".norm2"), p + ".mlp", H, W)
        if i < len(cfg["depths"]) - 1:
            t = dtm(t, f"layers.{i}.downsample", H, W)
            H, W = H // 2, W // 2
    t = ln(t, "norm").mean(1)
    return lin(t, "head")


@pytest.mark.parametrize("local_ws,size", [((0, 0, 2, 1), (64, 96)), ((0, 0, 4, 1), (96, 64)), ((0, 0, 2, 2), (128, 64))])
@pytest.mark.parametrize("impl", ["torchvision", "gather"])
def test_matches_official_semantics_oracle(tiny_io, tiny_sd, local_ws, size, impl):
    sd = {k: v.clone() for k, v in tiny_sd.items()}
    for k in sd:
        if "conv_offset" in k:  # fractional, mostly in-range sampling instead of all-outside
            sd[k] *= 0.05
    cfg = _tiny_config(tiny_io) | {"local_ws": list(local_ws)}
    if local_ws[3] != 1:  # a stage-4 window > 1 gives a Hi-Fi branch there too
        sd = _add_stage4_hifi(sd, cfg)
    model = LITv2(**cfg)
    model.load_state_dict(sd, strict=True)
    _set_impl(model, impl)
    model.eval()
    x = torch.randn(3, 3, *size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        ours = model(x)
        ref = _oracle_forward(sd, cfg, x)
    assert (ref[0] - ref[1]).abs().max() > 1e-3, "oracle output must depend on the input"
    torch.testing.assert_close(ours, ref, atol=1e-4, rtol=0)


def _add_stage4_hifi(sd: dict, cfg: dict) -> dict:
    """Re-shape stage-4 attention weights for a window > 1 (Lo-Fi/Hi-Fi split of the heads)."""
    g = torch.Generator().manual_seed(1)
    dim = cfg["embed_dim"] * 8
    heads = cfg["num_heads"][3]
    hd = dim // heads
    l_dim = int(heads * cfg["alpha"]) * hd
    h_dim = dim - l_dim
    shapes = {"l_q": (l_dim, dim), "l_kv": (2 * l_dim, dim), "l_proj": (l_dim, l_dim), "h_qkv": (3 * h_dim, dim), "h_proj": (h_dim, h_dim)}
    for j in range(cfg["depths"][3]):
        for name, (o, i) in shapes.items():
            p = f"layers.3.blocks.{j}.attn.{name}"
            sd[p + ".weight"] = torch.randn(o, i, generator=g) / math.sqrt(i)
            sd[p + ".bias"] = torch.randn(o, generator=g) * 0.1
    return sd


# ---------------------------------------------------------------- deformable conv


def test_gather_deform_conv_equals_torchvision():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 5, 8, 12, generator=g)
    weight = torch.randn(7, 5, 2, 2, generator=g)
    bias = torch.randn(7, generator=g)
    # offsets from fractional to far outside the map, both signs
    offset = torch.randn(2, 8, 4, 6, generator=g) * 3.0
    ref = deform_conv2d(x, offset, weight, bias, stride=2).permute(0, 2, 3, 1)
    x_cl = x.permute(0, 2, 3, 1)
    ours = deform_conv2x2s2_gather(x_cl, offset, weight, bias)
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)
    # integer offsets (exact corner hits, incl. -1 and the far edge) and zero offsets
    ints = torch.randint(-3, 4, offset.shape, generator=g).float()
    ref_i = deform_conv2d(x, ints, weight, bias, stride=2).permute(0, 2, 3, 1)
    torch.testing.assert_close(deform_conv2x2s2_gather(x_cl, ints, weight, bias), ref_i, atol=1e-5, rtol=1e-5)
    zero = deform_conv2x2s2_gather(x_cl, torch.zeros_like(offset), weight, bias)
    torch.testing.assert_close(zero, F.conv2d(x, weight, bias, stride=2).permute(0, 2, 3, 1), atol=1e-5, rtol=1e-5)


def test_offset_conv_starts_at_zero():
    model = litv2_s()
    for i in range(3):
        conv = model.layers[i].downsample.dconv.conv_offset
        assert conv.weight.abs().sum() == 0 and conv.bias.abs().sum() == 0


# ---------------------------------------------------------------- official weights via the filter


def test_checkpoint_filter_drops_imagenet_head(tiny_io, tiny_sd, tmp_path):
    cfg = _tiny_config(tiny_io) | {"num_classes": 0}
    model = LITv2(**cfg)
    filtered = checkpoint_filter_fn({"model": {"module." + k: v for k, v in tiny_sd.items()}}, model)
    assert not any(k.startswith("head.") for k in filtered)
    assert set(filtered) == set(model.state_dict())
    path = tmp_path / "official.pth"
    torch.save({"model": tiny_sd}, path)
    load_official_backbone(model, path)
    torch.testing.assert_close(model.state_dict()["norm.weight"], tiny_sd["norm.weight"])


def test_official_checkpoint_of_other_config_is_refused(tiny_sd, tmp_path):
    path = tmp_path / "official.pth"
    torch.save({"model": tiny_sd}, path)
    with pytest.raises(ValueError) as err:
        load_official_backbone(litv2_s(), path)
    msg = str(err.value)
    assert str(path) in msg and "shape mismatches" in msg and "layers.0.blocks.0.norm2.weight: checkpoint (32,) vs model (96,)" in msg
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_official_backbone(litv2_s(), tmp_path / "nope.pth")


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "x,match",
    [
        (torch.zeros(1, 1, 64, 64), "3 input channels, got 1"),
        (torch.zeros(1, 3, 64, 64, dtype=torch.uint8), "floating-point"),
        (torch.zeros(1, 3, 60, 64), "multiples of 32, got 60x64"),
        (torch.zeros(3, 64, 64), r"\(B, C, H, W\)"),
    ],
)
def test_bad_input_is_refused_clearly(tiny_io, x, match):
    model = LITv2(**_tiny_config(tiny_io))
    with pytest.raises(ValueError, match=match):
        model(x)


def test_non_square_input_gives_pooled_feature(tiny_io):
    model = LITv2(**(_tiny_config(tiny_io) | {"num_classes": 0})).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, 96, 160))
    assert out.shape == (2, model.num_features) and torch.isfinite(out).all()
