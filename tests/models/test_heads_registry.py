"""Grasp heads, model registry and configs."""

from __future__ import annotations

import json

import pytest
import torch

from fvitgrasp.models import HEAD_OUT_DIMS, GraspHead, GraspModel, ModelConfig, create_model, get_config, list_models


@pytest.mark.parametrize("head_type,out", [("rect", 5), ("rect_cossin", 6), ("polygon", 8)])
def test_paper_head_structure(head_type, out):
    head = GraspHead(768, head_type)
    linears = [m for m in head.modules() if isinstance(m, torch.nn.Linear)]
    assert [(l.in_features, l.out_features) for l in linears] == [(768, 2048), (2048, 1024), (1024, out)]
    acts = [m for m in head.modules() if isinstance(m, torch.nn.LeakyReLU)]
    drops = [m for m in head.modules() if isinstance(m, torch.nn.Dropout)]
    assert [a.negative_slope for a in acts] == [0.1, 0.1] and [d.p for d in drops] == [0.1, 0.1]
    assert head(torch.randn(4, 768)).shape == (4, out)
    assert HEAD_OUT_DIMS[head_type] == out


def test_unknown_head_type():
    with pytest.raises(ValueError, match="unknown head_type 'box'"):
        GraspHead(768, "box")
    with pytest.raises(ValueError, match="head_type must be one of"):
        get_config("fvit_grasp_s", head_type="box")


def test_registry_names_and_configs():
    assert set(list_models()) >= {"fvit_grasp_s", "fvit_grasp_m", "fvit_grasp_b", "fvit_grasp_tiny", "resnet50"}
    s = get_config("fvit_grasp_s")
    assert (s.embed_dim, s.depths, s.num_heads, s.alpha, s.local_ws) == (96, (2, 2, 6, 2), (3, 6, 12, 24), 0.9, (0, 0, 2, 1))
    m, b = get_config("fvit_grasp_m"), get_config("fvit_grasp_b")
    assert m.depths == (2, 2, 18, 2) and (b.embed_dim, b.num_heads) == (128, (4, 8, 16, 32))
    with pytest.raises(ValueError, match="unknown model 'vit'"):
        create_model("vit")
    with pytest.raises(ValueError, match=r"unknown model override\(s\) \['depth'\]"):
        create_model("fvit_grasp_tiny", depth=3)


@pytest.mark.parametrize("name,feature_dim", [("fvit_grasp_tiny", 256), ("resnet50", 2048)])
@pytest.mark.parametrize("head_type", ["rect", "rect_cossin", "polygon"])
def test_models_forward(name, feature_dim, head_type):
    model = create_model(name, head_type=head_type).eval()
    assert isinstance(model, GraspModel) and model.feature_dim == feature_dim
    h, w = model.config.img_size if name != "resnet50" else (64, 96)
    with torch.no_grad():
        y = model(torch.randn(2, 3, h, w))
    assert y.shape == (2, HEAD_OUT_DIMS[head_type]) and torch.isfinite(y).all()


def test_full_size_parameter_counts():
    s = create_model("fvit_grasp_s")
    backbone = sum(p.numel() for p in s.backbone.parameters())
    head = sum(p.numel() for p in s.head.parameters())
    assert backbone == 27_844_000 - (768 * 1000 + 1000)  # LITv2-S classifier minus its ImageNet head
    assert head == 768 * 2048 + 2048 + 2048 * 1024 + 1024 + 1024 * 5 + 5


def test_config_round_trip_through_json():
    cfg = get_config("fvit_grasp_tiny", head_type="polygon", img_size=(64, 96))
    data = json.loads(json.dumps(cfg.to_dict()))
    assert data["img_size"] == [64, 96] and data["depths"] == [1, 1, 2, 1]
    assert ModelConfig.from_dict(data) == cfg
    with pytest.raises(ValueError, match=r"unknown keys \['colour'\]"):
        ModelConfig.from_dict(data | {"colour": "red"})
    with pytest.raises(ValueError, match="multiples of 32"):
        ModelConfig.from_dict(data | {"img_size": [60, 64]})


@pytest.mark.parametrize("name", ["fvit_grasp_tiny", "resnet50"])
def test_bad_input_is_refused(name):
    model = create_model(name).eval()
    with pytest.raises(ValueError, match="3 input channels, got 4"):
        model(torch.zeros(1, 4, 64, 64))
    with pytest.raises(ValueError, match="floating-point"):
        model(torch.zeros(1, 3, 64, 64, dtype=torch.uint8))


def test_pretrained_official_init(litv2_reference_dir):
    model = create_model("fvit_grasp_tiny", pretrained=litv2_reference_dir / "litv2_tiny_official.pth")
    sd = torch.load(litv2_reference_dir / "litv2_tiny_official.pth", weights_only=True)["model"]
    for k, v in model.backbone.state_dict().items():
        torch.testing.assert_close(v, sd[k])
    with pytest.raises(ValueError, match="does not match the model configuration"):
        create_model("fvit_grasp_s", pretrained=litv2_reference_dir / "litv2_tiny_official.pth")


def test_spatial_head_sees_the_final_map_and_needs_its_input_size():
    from fvitgrasp.models.fast import optimize_for_inference

    assert get_config("fvit_grasp_xs").head_pool == "spatial"
    model = create_model("fvit_grasp_xs", head_type="rect_cossin", img_size=64).eval()
    assert model.head.in_dim == 2 * 2 * 16  # a 2x2 final map, 16 channels each
    x = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        out = model(x)
        assert out.shape == (2, 6)
        # the head's input keeps the map's layout: swapping two map positions changes it
        m = model.backbone.forward_map(x)
        swapped = m.clone()
        swapped[:, 0, 0], swapped[:, 1, 1] = m[:, 1, 1], m[:, 0, 0]
        a = model.head(model.spatial(m).flatten(1))
        b = model.head(model.spatial(swapped).flatten(1))
        assert not torch.allclose(a, b)
        torch.testing.assert_close(optimize_for_inference(model)(x), out, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="takes 64x64 inputs only, got 96x64"):
        model(torch.randn(1, 3, 64, 96))
    with pytest.raises(ValueError, match="head_pool must be"):
        get_config("fvit_grasp_xs", head_pool="max")
    with pytest.raises(ValueError, match="needs the litv2 backbone"):
        get_config("resnet50", head_pool="spatial")
