"""Trainer options: ImageNet init from an official checkpoint, mixed precision, settings checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.geometry.rects import apply_affine_to_points
from fvitgrasp.training.config import TrainConfig
from fvitgrasp.training.data import GraspTrainingSet, InputGeometry, split_indices
from fvitgrasp.training.module import GraspLitModule, warmup_cosine
from fvitgrasp.training.trainer import precision_warning, resolve_precision, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_pretrained_backbone_is_the_official_checkpoint(litv2_reference_dir):
    path = litv2_reference_dir / "litv2_tiny_official.pth"
    official = torch.load(path, weights_only=True, map_location="cpu")["model"]
    module = GraspLitModule("fvit_grasp_tiny", "rect", img_size=64, pretrained=str(path))
    own = module.model.backbone.state_dict()
    shared = [k for k in official if k in own]
    assert len(shared) > 50
    for k in shared:
        torch.testing.assert_close(own[k], official[k], msg=k)


def test_pretrained_is_refused_for_resnet():
    with pytest.raises(ValueError, match="no LITv2 backbone"):
        GraspLitModule("resnet50", "rect", img_size=64, pretrained="x.pth")


def test_bf16_mixed_run_exports_finite_weights(cornell_sample_dir, tmp_path):
    from safetensors.torch import load_file

    result = train(TrainConfig(
        dataset=str(cornell_sample_dir), out=str(tmp_path), model="fvit_grasp_tiny", img_size=64,
        crop_size=240, batch_size=4, max_steps=2, epochs=-1, num_workers=0, progress_bar=False,
        precision="bf16-mixed", accelerator="cpu",
    ))
    assert result.global_step == 2
    weights = load_file(str(result.last_path))
    floats = [t for t in weights.values() if t.is_floating_point()]
    assert floats and all(t.dtype == torch.float32 and torch.isfinite(t).all() for t in floats)
    config = json.loads((tmp_path / "train_config.json").read_text())
    assert config["precision"] == "bf16-mixed"


def test_resolve_precision():
    # "mixed" on a CPU is bf16 only where the CPU computes it natively
    assert resolve_precision("mixed", "cpu", cpu_bf16=True) == "bf16-mixed"
    assert resolve_precision("mixed", "cpu", cpu_bf16=False) == "32-true"
    assert resolve_precision("mixed", "cuda") == "16-mixed"
    assert resolve_precision("32-true", "cpu") == "32-true"
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp8", "cpu")


def test_emulated_bf16_on_a_cpu_is_called_slow():
    message = precision_warning("bf16-mixed", "cpu", cpu_bf16=False)
    assert message and "emulated" in message and "32-true" in message
    assert precision_warning("bf16-mixed", "cpu", cpu_bf16=True) is None
    assert precision_warning("32-true", "cpu", cpu_bf16=False) is None
    assert precision_warning("16-mixed", "cuda", cpu_bf16=False) is None


def test_warmup_cosine_schedule():
    assert warmup_cosine(0, 10, 100) == pytest.approx(0.1)
    assert warmup_cosine(9, 10, 100) == pytest.approx(1.0)
    assert warmup_cosine(10, 10, 100) == pytest.approx(1.0)
    assert warmup_cosine(55, 10, 100) == pytest.approx(0.5)
    assert warmup_cosine(100, 10, 100) == pytest.approx(0.0)
    assert warmup_cosine(0, 0, 100) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(img_size=100), "multiple of 32"),
        (dict(head="angle"), "head"),
        (dict(split="kfold"), "split"),
        (dict(fold=5), "fold"),
        (dict(epochs=-1, max_steps=-1), "epochs"),
        (dict(val_every=0), "val_every"),
        (dict(num_workers=-1), "num_workers"),
        (dict(warmup_steps=-5), "warmup_steps"),
        (dict(weight_decay=-0.1), "weight_decay"),
        (dict(max_steps=0), "max_steps"),
        (dict(val_fraction=-0.1), "val_fraction"),
    ],
)
def test_bad_config(kw, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(dataset="d", out="o", **kw)


def test_config_round_trip():
    cfg = TrainConfig(dataset="d", out="o", head="polygon", fold=2)
    again = TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    with pytest.raises(ValueError, match="unknown TrainConfig keys"):
        TrainConfig.from_dict({**cfg.to_dict(), "lr_max": 1})


def test_splits_partition_and_object_blocks(cornell_sample_dir):
    ds = CornellDataset(cornell_sample_dir)
    for mode in ("image", "object"):
        tests = [split_indices(ds, mode, k, 5)[1] for k in range(5)]
        assert sorted(np.concatenate(tests).tolist()) == list(range(len(ds)))
        train_idx, test_idx = split_indices(ds, mode, 0, 5)
        assert set(train_idx).isdisjoint(test_idx)
    with pytest.raises(ValueError, match="fewer than folds"):
        split_indices(ds, "image", 0, 11)


def test_training_samples_vary_per_draw_and_stay_in_frame(cornell_sample_dir):
    ds = CornellDataset(cornell_sample_dir)
    tset = GraspTrainingSet(ds, np.arange(3), InputGeometry(64, 240), "rect", cache_images=True)
    torch.manual_seed(0)
    draws = [tset[0] for _ in range(6)]
    targets = torch.stack([y for _, y in draws])
    assert targets.shape == (6, 5)
    assert (targets[1:] - targets[0]).abs().max() > 1e-3  # new positive / augmentation each draw
    assert ((targets[:, :2] >= 0) & (targets[:, :2] <= 1)).all()  # grasp centres inside the input
    torch.manual_seed(0)
    again = torch.stack([tset[0][1] for _ in range(6)])
    torch.testing.assert_close(again, targets)  # reproducible from the torch seed


def test_grasp_outside_every_jitter_falls_back_to_the_centre_crop(cornell_sample_dir):
    from fvitgrasp.training.config import AugmentConfig

    ds = CornellDataset(cornell_sample_dir)
    # a 40-px crop around the image centre leaves pcd0100's grasps (near y = 300) outside
    tset = GraspTrainingSet(ds, np.arange(1), InputGeometry(64, 40), "rect",
                            AugmentConfig(max_rotation_deg=0, max_translation_px=1))
    image, rect = tset.sample(0, np.random.default_rng(0))
    assert image.shape == (64, 64, 3) and len(rect) == 1
    assert rect.cy[0] > 64  # the target is kept, outside the input


def test_output_bias_starts_at_the_mean_training_target(cornell_sample_dir):
    from fvitgrasp.models.encoding import encode_targets
    from fvitgrasp.models.registry import create_model
    from fvitgrasp.training.trainer import init_output_bias

    ds = CornellDataset(cornell_sample_dir)
    geometry = InputGeometry(64, 360)
    idx = np.arange(len(ds))
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64).eval()
    init_output_bias(model, ds, idx, geometry, "rect_cossin")
    expected = np.concatenate([
        encode_targets(ds[i].positives.transformed(geometry.affine((640, 480))), "rect_cossin", (64, 64))
        for i in idx]).mean(axis=0)
    np.testing.assert_allclose(model.head.mlp[-1].bias.detach().numpy(), expected, rtol=1e-5, atol=1e-6)
    assert 0.3 < expected[0] < 0.7 and 0.3 < expected[1] < 0.7  # the crop's middle, not its corner


def test_grasp_centred_samples_crop_about_the_drawn_positive(cornell_sample_dir):
    from fvitgrasp.training.config import AugmentConfig
    from fvitgrasp.training.data import GraspEvaluationSet

    ds = CornellDataset(cornell_sample_dir)
    geometry = InputGeometry(64, 128, "grasp")
    still = GraspTrainingSet(ds, np.arange(3), geometry, "rect",
                             AugmentConfig(max_rotation_deg=0, max_translation_px=0), positive="first")
    for i in range(3):
        _, rect = still.sample(i, np.random.default_rng(i))
        np.testing.assert_allclose(rect.centers[0], [31.5, 31.5], atol=1e-6)  # first positive, centred
    moved = GraspTrainingSet(ds, np.arange(3), geometry, "rect",
                             AugmentConfig(max_rotation_deg=0, max_translation_px=20, zoom_range=(1.0, 1.0)),
                             positive="first")
    offsets = np.array([moved.sample(0, np.random.default_rng(k))[1].centers[0] - 31.5 for k in range(20)])
    assert np.abs(offsets).max() <= 10 + 1e-6  # 20 scene px = 10 input px at 128 -> 64
    assert np.abs(offsets).max() > 3  # but shifted
    # validation: a fixed offset per scene, the same every epoch, about the first positive
    val = GraspEvaluationSet(ds, np.arange(3), geometry, centre_offset_px=20)
    A0, A1 = val[0]["A"], val[0]["A"]
    np.testing.assert_allclose(A0, A1)
    centre = apply_affine_to_points(A0, ds[0].positives.centers[:1])[0]
    assert np.all(np.abs(centre - 31.5) <= 10 + 1e-6)
    with pytest.raises(ValueError, match="needs the point to crop about"):
        geometry.affine((640, 480))


def test_weight_by_positives_draws_scenes_with_few_grasps_more_often(cornell_sample_dir):
    from fvitgrasp.training.data import make_loader

    cornell = CornellDataset(cornell_sample_dir)
    train_set = GraspTrainingSet(cornell, np.arange(len(cornell)), InputGeometry(64, 240), "rect")
    counts = train_set.n_positives
    assert counts.min() < counts.max()  # the sample's scenes differ, or this test shows nothing
    assert train_set.draw_weights(0.0) is None
    weights = train_set.draw_weights(1.0)
    loader = make_loader(train_set, 4, train=True, seed=3, weights=weights)
    n_epochs = 400
    drawn = np.concatenate([list(iter(loader.sampler)) for _ in range(n_epochs)])
    assert len(drawn) == n_epochs * len(cornell)  # an epoch is still one scene count of draws
    share = np.bincount(drawn, minlength=len(cornell)) / len(drawn)
    expected = (1.0 / counts) / (1.0 / counts).sum()
    np.testing.assert_allclose(share, expected, atol=0.02)
    few, many = int(np.argmin(counts)), int(np.argmax(counts))
    assert share[few] > share[many]
    # the same seed draws the same scenes
    first, second = (list(iter(make_loader(train_set, 4, train=True, seed=3, weights=weights).sampler))
                     for _ in range(2))
    assert first == second


def test_weight_by_positives_is_checked():
    from fvitgrasp.training.data import make_loader

    with pytest.raises(ValueError, match="weight_by_positives must be >= 0"):
        TrainConfig(dataset="d", out="o", weight_by_positives=-1.0)
    with pytest.raises(ValueError, match="training loader"):
        make_loader(list(range(3)), 2, train=False, weights=np.ones(3))
    with pytest.raises(ValueError, match="2 draw weights for a dataset of 3"):
        make_loader(list(range(3)), 2, train=True, weights=np.ones(2))
