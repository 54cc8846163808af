"""GraspDetector: input checks, the input map and its inverse, checkpoint loading."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.inference import GraspDetector
from fvitgrasp.models.checkpoint_io import save_checkpoint
from fvitgrasp.models.encoding import encode_targets
from fvitgrasp.models.registry import create_model


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class ConstantModel(nn.Module):
    """Outputs the same head vector for every image (a known answer for the geometry)."""

    def __init__(self, vector: np.ndarray):
        super().__init__()
        self.register_buffer("vector", torch.as_tensor(vector, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        assert x.ndim == 4 and x.shape[1] == 3 and x.dtype == torch.float32
        return self.vector.expand(x.shape[0], -1)


def _constant_detector(rect_input: GraspRects, head: str, img_size=64, crop_size=240) -> GraspDetector:
    vec = encode_targets(rect_input, head, (img_size, img_size))[0]
    return GraspDetector(ConstantModel(vec), head, img_size, crop_size)


@pytest.mark.parametrize("head", ["rect", "rect_cossin", "polygon"])
def test_prediction_is_mapped_back_to_image_pixels(head):
    # a rectangle at the input centre, 16 x 8 input pixels, 0.3 rad
    rect_input = GraspRects([31.5, 31.5, 0.3, 16.0, 8.0])
    det = _constant_detector(rect_input, head)
    rgb = np.zeros((480, 640, 3), np.uint8)
    pred = det.predict(rgb)
    assert len(pred) == 1
    scale = 240 / 64  # crop of 240 scene px -> 64 input px
    expected = GraspRects([319.5, 239.5, 0.3, 16 * scale, 8 * scale])
    assert pred.allclose(expected, atol=1e-3), pred


@pytest.mark.parametrize("head", ["rect", "rect_cossin", "polygon"])
def test_off_centre_prediction_is_mapped_back_by_the_inverse_crop(head):
    # input pixel (10, 50) is 21.5 px left of / 18.5 px below the input centre (31.5, 31.5);
    # one input pixel is 240 / 64 = 3.75 scene pixels, so the scene centre (319.5, 239.5)
    # moves by (-80.625, +69.375)
    rect_input = GraspRects([10.0, 50.0, -1.2, 12.0, 6.0])
    pred = _constant_detector(rect_input, head).predict(np.zeros((480, 640, 3), np.uint8))
    expected = GraspRects([319.5 - 80.625, 239.5 + 69.375, -1.2, 45.0, 22.5])
    assert pred.allclose(expected, atol=1e-3), pred


def test_crop_is_clipped_to_small_images_and_batches_mix_sizes():
    rect_input = GraspRects([31.5, 31.5, -1.0, 32.0, 16.0])
    det = _constant_detector(rect_input, "rect_cossin", crop_size=240)
    small = np.zeros((100, 160, 3), np.uint8)  # short side 100 < crop 240
    big = np.zeros((480, 640, 3), np.uint8)
    a, b = det.predict_batch([small, big], batch_size=1)
    assert a.allclose(GraspRects([79.5, 49.5, -1.0, 50.0, 25.0]), atol=1e-3)
    assert b.cx[0] == pytest.approx(319.5) and b.w[0] == pytest.approx(120.0)


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((48, 64, 3), np.float32), "uint8"),
        (np.zeros((48, 64, 4), np.uint8), "3 colour channels"),
        (np.zeros((48, 64), np.uint8), "3 dimensions"),
        (np.zeros((2, 48, 64, 3), np.uint8), "3 dimensions"),
        (np.zeros((0, 64, 3), np.uint8), "64x0 pixels; a grasp needs an image of at least 16x16"),
        (np.zeros((1, 1, 3), np.uint8), "1x1 pixels"),
        ([[0, 0, 0]], "numpy array"),
    ],
)
def test_bad_images_are_clear_value_errors(image, match):
    det = _constant_detector(GraspRects([31.5, 31.5, 0.0, 16.0, 8.0]), "rect")
    with pytest.raises(ValueError, match=match):
        det.predict(image)


def test_predict_batch_rejects_an_array_and_names_the_bad_item():
    det = _constant_detector(GraspRects([31.5, 31.5, 0.0, 16.0, 8.0]), "rect")
    good = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="list"):
        det.predict_batch(good)
    with pytest.raises(ValueError, match=r"images\[1\]"):
        det.predict_batch([good, good[..., :2]])


def test_from_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    path = save_checkpoint(tmp_path / "m.safetensors", model,
                           {"head_type": "rect_cossin", "img_size": 64, "crop_size": 200})
    det = GraspDetector.from_checkpoint(path)
    assert (det.head_type, det.img_size, det.crop_size) == ("rect_cossin", 64, 200)
    rgb = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    p1, p2 = det.predict(rgb), det.predict(rgb)
    assert p1.allclose(p2)  # eval mode: deterministic
    # the saved weights are the ones predicting: the same as the model they came from, not
    # what a freshly initialised copy of its architecture says
    assert p1.allclose(GraspDetector(model, "rect_cossin", 64, 200).predict(rgb))
    torch.manual_seed(1)
    other = GraspDetector(create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64), "rect_cossin", 64, 200)
    assert not p1.allclose(other.predict(rgb))
    assert np.all(np.isfinite(p1.array))
    assert -math.pi / 2 <= p1.theta[0] < math.pi / 2


def test_fast_inference_copy_predicts_what_the_trained_model_does():
    torch.manual_seed(0)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    for m in model.modules():  # non-trivial BatchNorm statistics, so folding has work to do
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    exact = GraspDetector(model, "rect_cossin", 64, 200, fast=False)
    fast = GraspDetector(model, "rect_cossin", 64, 200)
    assert fast.fast and fast._forward is not fast.model  # a folded copy, the original untouched
    rgb = np.random.default_rng(1).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    a, b = exact.predict(rgb), fast.predict(rgb)
    assert np.abs(a.array - b.array).max() < 1e-3, (a, b)
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())


def test_compiled_detector_predicts_what_the_fast_one_does_without_compiling_again():
    torch.manual_seed(0)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    fast = GraspDetector(model, "rect_cossin", 64, 200)
    compiled = GraspDetector(model, "rect_cossin", 64, 200, compile=True)
    if compiled.backend != "compile":
        pytest.skip("torch.compile cannot compile on this machine (the detector warned and runs uncompiled)")
    assert compiled.setup_s > 0
    rng = np.random.default_rng(2)
    from torch._dynamo.utils import counters

    frames0 = counters["stats"]["unique_graphs"]
    for _ in range(2):
        rgb = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
        a, b = fast.predict(rgb), compiled.predict(rgb)
        assert np.abs(a.array - b.array).max() < 1e-3, (a, b)
    # the graph compiled at load serves real images: no second compile (slower, unfrozen)
    assert counters["stats"]["unique_graphs"] == frames0


def test_a_detector_that_cannot_compile_warns_and_runs_uncompiled(monkeypatch):
    import fvitgrasp.models.fast as fast_module

    def fail(*args, **kwargs):
        raise RuntimeError("torch.compile failed: no C++ compiler")

    monkeypatch.setattr(fast_module, "compile_for_inference", fail)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    with pytest.warns(UserWarning, match="no C\\+\\+ compiler"):
        det = GraspDetector(model, "rect_cossin", 64, 200, compile=True)
    assert det.backend == "fast"
    assert det.predict(np.zeros((240, 320, 3), dtype=np.uint8)).array.shape == (1, 5)


def test_onnxruntime_detector_predicts_what_the_fast_one_does():
    torch.manual_seed(0)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    fast = GraspDetector(model, "rect_cossin", 64, 200)
    det = GraspDetector(model, "rect_cossin", 64, 200, dtype="bf16")
    assert det.accelerate("onnxruntime") == "onnxruntime" == det.backend
    assert det.dtype == "fp32" and det.setup_s > 0  # ONNX Runtime computes in float32
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(3)]
    for a, b in zip(fast.predict_batch(images), det.predict_batch(images)):  # a batch of 3: dynamic axis
        assert np.abs(a.array - b.array).max() < 1e-3, (a, b)


def test_int8_onnxruntime_detector_predicts_close_to_float32():
    """The shipped zoom stage with int8 linears, on plain boxes drawn about its crop centre:
    its rectangles' centres stay within a pixel of float32's. A plain box is far from the
    scenes it was trained on, and its angle there is less settled (4 degrees apart for the
    zoom of b8ab3a0 on one of these boxes): the rendered scenes' check, angles included, is
    tests/sim/test_pretrained_unseen.py (530 held-out scenes: 0.2 px, 0.1 degree median)."""
    fast = GraspDetector.from_pretrained("drake-bin").zoom_stage
    det = GraspDetector.from_pretrained("drake-bin").zoom_stage
    assert det.accelerate("onnxruntime-int8") == "onnxruntime-int8" and det.dtype == "int8"
    fp32 = GraspDetector.from_pretrained("drake-bin").zoom_stage
    fp32.accelerate("onnxruntime")
    assert det._forward.size_mb < 0.5 * fp32._forward.size_mb  # the linears' weights, most of it, in a byte
    rng = np.random.default_rng(0)
    for _ in range(3):
        img = np.full((480, 640, 3), 70, np.uint8)
        cx, cy, w, h = 320 + rng.integers(-30, 30), 240 + rng.integers(-30, 30), rng.integers(30, 80), rng.integers(60, 120)
        img[cy - h // 2:cy + h // 2, cx - w // 2:cx + w // 2] = (200, 180, 60)
        a = fast.predict(img, centre=(320.0, 240.0)).array[0]
        b = det.predict(img, centre=(320.0, 240.0)).array[0]
        assert np.hypot(*(a[:2] - b[:2])) < 1.0 and abs(np.degrees(a[2] - b[2])) < 10.0, (a, b)


def test_auto_backend_keeps_the_fastest_it_measured(monkeypatch):
    import fvitgrasp.inference as inference
    import fvitgrasp.models.fast as fast_module

    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    assert inference.auto_backends(torch.device("cpu"), int8=True)[:3] == ("fast", "onnxruntime", "onnxruntime-int8")
    assert "onnxruntime-int8" not in inference.auto_backends(torch.device("cpu"))  # reduced precision: asked for
    monkeypatch.setattr(inference, "auto_backends", lambda device, int8=False: ("fast", "onnxruntime"))
    for ort_ms, expected in ((5.0, "onnxruntime"), (50.0, "fast")):
        monkeypatch.setattr(inference, "_median_ms", lambda fn, x, rounds, ort_ms=ort_ms:
                            ort_ms if isinstance(fn, fast_module.OnnxRuntimeForward) else 20.0)
        det = GraspDetector(model, "rect_cossin", 64, 200)
        assert det.accelerate("auto") == expected == det.backend
        assert det.backend_ms == {"fast": 20.0, "onnxruntime": ort_ms}
        assert det.predict(np.zeros((240, 320, 3), dtype=np.uint8)).array.shape == (1, 5)

    def fail(*args, **kwargs):
        raise RuntimeError("onnxruntime is not installed")

    monkeypatch.setattr(fast_module, "onnxruntime_for_inference", fail)
    det = GraspDetector(model, "rect_cossin", 64, 200)
    assert det.accelerate("auto") == "fast"  # what cannot run is skipped, and said why
    assert det.backend_ms["onnxruntime"] == "unavailable: onnxruntime is not installed"
    with pytest.raises(RuntimeError, match="not installed"):  # asked for by name: an error
        det.accelerate("onnxruntime")
    with pytest.raises(ValueError, match="backend must be one of fast, compile, onnxruntime, onnxruntime-int8, auto"):
        det.accelerate("tensorrt")
    with pytest.raises(ValueError, match="fast=True"):
        GraspDetector(model, "rect_cossin", 64, 200, fast=False).accelerate("fast")


def test_auto_tries_torch_compile_only_where_it_pays(monkeypatch):
    import fvitgrasp.inference as inference

    monkeypatch.setattr(inference, "native_bf16", lambda device: False)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    assert inference.auto_backends(torch.device("cpu")) == ("fast", "onnxruntime")
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512")
    assert "compile" in inference.auto_backends(torch.device("cpu"))
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    monkeypatch.setattr(inference, "native_bf16", lambda device: True)
    assert "compile" in inference.auto_backends(torch.device("cpu"))


def test_checkpoint_without_crop_uses_the_short_side(tmp_path):
    model = create_model("fvit_grasp_tiny", head_type="rect", img_size=64)
    path = save_checkpoint(tmp_path / "m.safetensors", model, {})
    det = GraspDetector.from_checkpoint(path)
    assert det.img_size == 64 and det.crop_size is None
    A = det.input_map((640, 480))
    assert A[0, 0] == pytest.approx(64 / 480)


def test_checkpoint_of_another_configuration_lists_keys(tmp_path, rewrite_checkpoint_record):
    model = create_model("fvit_grasp_tiny", head_type="rect", img_size=64)
    path = save_checkpoint(tmp_path / "m.safetensors", model, {"crop_size": 240})
    # 8 outputs, the weights have 5
    rewrite_checkpoint_record(path, lambda r: r["model_config"].update(head_type="polygon"))
    with pytest.raises(ValueError, match="head"):
        GraspDetector.from_checkpoint(path)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        GraspDetector.from_checkpoint(tmp_path / "nope.safetensors")


def test_bf16_detector_runs_in_bf16_and_predicts_close_to_fp32():
    torch.manual_seed(0)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    fp32 = GraspDetector(model, "rect_cossin", 64, 200)
    bf16 = GraspDetector(model, "rect_cossin", 64, 200, dtype="bf16")
    assert fp32.dtype == "fp32" and bf16.dtype == "bf16"
    assert {p.dtype for p in bf16._forward.inner.head.parameters()} == {torch.bfloat16}
    assert next(model.parameters()).dtype == torch.float32  # the trainable original untouched
    rng = np.random.default_rng(3)
    for _ in range(3):
        rgb = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
        a, b = fp32.predict(rgb).array[0], bf16.predict(rgb).array[0]
        assert np.abs(a[[0, 1, 3, 4]] - b[[0, 1, 3, 4]]).max() < 2.0, (a, b)  # pixels of the 240 x 320 image
        assert abs((a[2] - b[2] + math.pi / 2) % math.pi - math.pi / 2) < math.radians(3), (a, b)


@pytest.mark.parametrize("native", [True, False])
def test_dtype_auto_is_bf16_only_where_the_device_computes_it_natively(monkeypatch, native):
    import fvitgrasp.inference as inference

    monkeypatch.setattr(inference, "native_bf16", lambda device: native)
    model = create_model("fvit_grasp_tiny", head_type="rect", img_size=64)
    assert GraspDetector(model, "rect", 64, 200, dtype="auto").dtype == ("bf16" if native else "fp32")
    assert GraspDetector(model, "rect", 64, 200, dtype="auto", fast=False).dtype == "fp32"


def test_bad_dtypes_are_refused_saying_what_is_expected():
    model = create_model("fvit_grasp_tiny", head_type="rect", img_size=64)
    with pytest.raises(ValueError, match="fp32, bf16, auto.*'fp16'"):
        GraspDetector(model, "rect", 64, 200, dtype="fp16")
    with pytest.raises(ValueError, match="needs fast=True"):
        GraspDetector(model, "rect", 64, 200, dtype="bf16", fast=False)


def _zoom_detector(rect_input: GraspRects, img_size=64, crop_size=128) -> GraspDetector:
    vec = encode_targets(rect_input, "rect_cossin", (img_size, img_size))[0]
    return GraspDetector(ConstantModel(vec), "rect_cossin", img_size, crop_size,
                         metadata={"crop_centre": "grasp"})


def test_a_refiner_predicts_on_a_crop_about_the_first_stages_centre():
    # first stage: a rectangle at scene (319.5 - 80.625, 239.5 + 69.375) (see above)
    first = _constant_detector(GraspRects([10.0, 50.0, -1.2, 12.0, 6.0]), "rect_cossin")
    # zoom: 128 scene px -> 64 input px (2 scene px each); its answer sits 8 input px right of
    # its input's centre, at another angle and size
    zoom = _zoom_detector(GraspRects([31.5 + 8, 31.5, 0.4, 20.0, 5.0]))
    det = GraspDetector(first.model, "rect_cossin", 64, 240, refiner=zoom)
    rgb = np.zeros((480, 640, 3), np.uint8)
    coarse = first.predict(rgb)
    refined = det.predict(rgb)
    cx, cy = coarse.centers[0]
    assert refined.allclose(GraspRects([cx + 16, cy, 0.4, 40.0, 10.0]), atol=1e-3), refined
    # the same through predict_about, and two images with two centres
    about = zoom.predict_about([rgb, rgb], [(cx, cy), (100.0, 50.0)])
    assert about[0].allclose(refined, atol=1e-6)
    assert about[1].allclose(GraspRects([116.0, 50.0, 0.4, 40.0, 10.0]), atol=1e-3)


def test_a_given_centre_skips_the_first_stage_and_crops_there():
    first = _constant_detector(GraspRects([10.0, 50.0, -1.2, 12.0, 6.0]), "rect_cossin")
    zoom = _zoom_detector(GraspRects([31.5 + 8, 31.5, 0.4, 20.0, 5.0]))
    det = GraspDetector(first.model, "rect_cossin", 64, 240, refiner=zoom)
    rgb = np.zeros((480, 640, 3), np.uint8)
    assert det.zooms and zoom.zooms and not first.zooms
    calls = []
    first_run = det._run
    det._run = lambda *a, **k: calls.append(1) or first_run(*a, **k)
    about = det.predict(rgb, centre=(200.0, 100.0))
    assert calls == []  # the first stage did not run
    assert about.allclose(GraspRects([216.0, 100.0, 0.4, 40.0, 10.0]), atol=1e-3), about
    assert zoom.predict(rgb, centre=(200.0, 100.0)).allclose(about, atol=1e-6)  # a zoom model alone
    # a centre off the image is moved onto its edge (a crop of black is nothing it trained on)
    assert det.predict(rgb, centre=(-50.0, 100.0)).allclose(det.predict(rgb, centre=(0.0, 100.0)), atol=1e-6)
    assert not det.predict(rgb).allclose(about, atol=1.0)  # without a centre: both stages
    with pytest.raises(ValueError, match="needs a zoom stage: this detector has no refiner"):
        first.predict(rgb, centre=(200.0, 100.0))
    with pytest.raises(ValueError, match="centre must be finite"):
        det.predict(rgb, centre=(np.nan, 100.0))


def test_a_zoom_detector_alone_and_a_refiner_that_is_not_one_are_refused():
    zoom = _zoom_detector(GraspRects([31.5, 31.5, 0.0, 20.0, 5.0]))
    rgb = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(ValueError, match="zoom detector .*refines another detector"):
        zoom.predict(rgb)
    first = _constant_detector(GraspRects([31.5, 31.5, 0.0, 16.0, 8.0]), "rect")
    with pytest.raises(ValueError, match="predict_about is for a zoom detector"):
        first.predict_about([rgb], [(1.0, 2.0)])
    with pytest.raises(ValueError, match="refiner must be a zoom GraspDetector"):
        GraspDetector(first.model, "rect", 64, 240, refiner=first)
    with pytest.raises(ValueError, match="2 centres"):
        zoom.predict_about([rgb], [(1.0, 2.0), (3.0, 4.0)])


def _two_stage_checkpoints(tmp_path):
    """(first, zoom): checkpoint paths of a first stage (200-px centre crop) and a zoom stage
    (96-px crop about a given centre), the same tiny model."""
    torch.manual_seed(0)
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin", img_size=64)
    first = save_checkpoint(tmp_path / "first.safetensors", model,
                            {"head_type": "rect_cossin", "img_size": 64, "crop_size": 200})
    zoom = save_checkpoint(tmp_path / "zoom.safetensors", model,
                           {"head_type": "rect_cossin", "img_size": 64, "crop_size": 96, "crop_centre": "grasp"})
    return first, zoom


def test_refiner_checkpoints_load_by_path_and_auto_means_none_for_own_checkpoints(tmp_path):
    first, zoom = _two_stage_checkpoints(tmp_path)
    assert GraspDetector.from_checkpoint(first).refiner is None  # "auto": not a shipped checkpoint
    det = GraspDetector.from_checkpoint(first, refiner=zoom)
    assert det.refiner is not None and det.refiner.is_zoom and det.refiner.crop_size == 96
    rgb = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    coarse = GraspDetector.from_checkpoint(first).predict(rgb)
    centre = np.clip(coarse.centers[0], 0, (159, 119))  # a centre off the image crops at its edge
    assert det.predict(rgb).allclose(det.refiner.predict_about([rgb], [tuple(centre)])[0])
    assert GraspDetector.from_checkpoint(first, refiner="none").refiner is None
    with pytest.raises(ValueError, match="refiner .*first.safetensors: not a zoom checkpoint"):
        GraspDetector.from_checkpoint(first, refiner=first)
    with pytest.raises(FileNotFoundError, match="refiner .*nothing.safetensors"):
        GraspDetector.from_checkpoint(first, refiner=tmp_path / "nothing.safetensors")
    with pytest.raises(FileNotFoundError, match="checkpoint .*gone.safetensors does not exist"):
        GraspDetector.from_checkpoint(tmp_path / "gone.safetensors", refiner=zoom)


def test_compile_zoom_compiles_the_zoom_stage_only_and_is_refused_without_one(tmp_path, monkeypatch):
    import fvitgrasp.inference as inference

    compiled = []
    monkeypatch.setattr(inference.GraspDetector, "_compile",
                        lambda self: (compiled.append(self.crop_centre), setattr(self, "backend", "compile")))
    first, zoom = _two_stage_checkpoints(tmp_path)
    det = GraspDetector.from_checkpoint(first, refiner=zoom, compile="zoom")
    assert compiled == ["grasp"] and det.backend == "fast" and det.refiner.backend == "compile"
    compiled.clear()
    GraspDetector.from_checkpoint(first, refiner=zoom, compile=True)
    assert sorted(compiled) == ["grasp", "image"]  # both stages
    compiled.clear()
    alone = GraspDetector.from_checkpoint(zoom, compile="zoom")  # a zoom checkpoint is its own zoom stage
    assert compiled == ["grasp"] and alone.backend == "compile"
    with pytest.raises(ValueError, match="compile='zoom': .*first.safetensors has no zoom stage"):
        GraspDetector.from_checkpoint(first, compile="zoom")
    with pytest.raises(ValueError, match="compile must be True, False or 'zoom'"):
        GraspDetector.from_checkpoint(first, compile="yes")
