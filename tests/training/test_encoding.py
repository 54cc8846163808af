"""Round trips of the grasp-target encodings and the image normalisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fvitgrasp.data.augment import random_affine, warp_image
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.encoding import (
    HEAD_OUTPUT_DIMS,
    HYPOTHESES,
    decode_outputs,
    encode_targets,
    images_to_tensor,
    input_affine,
    output_dim,
    split_hypotheses,
    warp_to_tensor,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

HEADS = sorted(set(HEAD_OUTPUT_DIMS) - {"rect_cossin_mh"})  # its outputs are not its targets: below


def _random_rects(rng: np.random.Generator, n: int, size=(224, 160)) -> GraspRects:
    w, h = size
    return GraspRects(
        np.column_stack(
            [
                rng.uniform(0, w, n),
                rng.uniform(0, h, n),
                rng.uniform(-math.pi / 2, math.pi / 2, n),
                rng.uniform(5, 80, n),
                rng.uniform(5, 40, n),
            ]
        )
    )


@pytest.mark.parametrize("head", HEADS)
@pytest.mark.parametrize("size", [(224, 224), (224, 160)])
def test_round_trip(head, size):
    rects = _random_rects(np.random.default_rng(1), 50, size)
    targets = encode_targets(rects, head, size)
    assert targets.shape == (50, output_dim(head))
    assert targets.dtype == np.float32
    back = decode_outputs(targets, head, size)
    assert back.allclose(rects, atol=1e-3)


def test_rect_encoding_values():
    rects = GraspRects([112.0, 56.0, -math.pi / 4, 44.8, 22.4])
    t = encode_targets(rects, "rect", (224, 224))[0]
    np.testing.assert_allclose(t, [0.5, 0.25, -0.5, 0.2, 0.1], atol=1e-6)
    c = encode_targets(rects, "rect_cossin", (224, 224))[0]
    np.testing.assert_allclose(c, [0.5, 0.25, 0.0, -1.0, 0.2, 0.1], atol=1e-6)


def test_cossin_is_continuous_across_the_angle_seam():
    """theta just below +pi/2 and at -pi/2 are the same grasp: close in cos/sin, far in raw."""
    a = GraspRects([[100, 100, math.pi / 2 - 1e-3, 40, 20], [100, 100, -math.pi / 2, 40, 20]])
    cossin = encode_targets(a, "rect_cossin", (224, 224))
    raw = encode_targets(a, "rect", (224, 224))
    assert np.abs(cossin[0] - cossin[1]).max() < 1e-2
    assert abs(raw[0, 2] - raw[1, 2]) > 1.9


def test_decode_accepts_unnormalised_cossin_and_torch():
    out = torch.tensor([[0.5, 0.5, 0.0, 3.0, 0.2, 0.1]])  # (cos, sin) = 3 * (0, 1)
    r = decode_outputs(out, "rect_cossin", (100, 100))
    assert r.theta[0] == pytest.approx(math.pi / 4)
    assert r.w[0] == pytest.approx(20.0)


def test_decode_negative_lengths_are_valid_rects():
    r = decode_outputs(np.array([0.5, 0.5, 0.1, -0.2, -0.1]), "rect", (100, 100))
    assert r.w[0] == pytest.approx(20.0) and r.h[0] == pytest.approx(10.0)


def test_bad_head_and_shape():
    with pytest.raises(ValueError, match="unknown head_type"):
        output_dim("angle")
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        decode_outputs(np.zeros((2, 5)), "rect_cossin", (64, 64))


def test_images_to_tensor():
    img = np.full((8, 6, 3), 255, np.uint8)
    x = images_to_tensor(img)
    assert x.shape == (1, 3, 8, 6)
    np.testing.assert_allclose(x[0, :, 0, 0].numpy(), (1 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225]), rtol=1e-5)
    with pytest.raises(ValueError, match="uint8"):
        images_to_tensor(img.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        images_to_tensor(np.zeros((8, 6, 4), np.uint8))


def test_input_affine_is_centre_crop_and_clips_to_short_side():
    A = input_affine((640, 480), 224, 360)
    # the scene centre goes to the input centre; 360 px of scene become 224 px
    # (pixel centres at integers: a half-pixel slip here would move every prediction)
    centre = A @ np.array([319.5, 239.5, 1.0])
    np.testing.assert_allclose(centre[:2], [111.5, 111.5], atol=1e-9)
    assert A[0, 0] == pytest.approx(224 / 360, rel=1e-12)
    # the crop window's outer edges, x in [139.5, 499.5], land on the input's, [-0.5, 223.5]
    edges = A @ np.array([[139.5, 59.5, 1.0], [499.5, 419.5, 1.0]]).T
    np.testing.assert_allclose(edges[:2].T, [[-0.5, -0.5], [223.5, 223.5]], atol=1e-9)
    small = input_affine((300, 200), 224, 360)  # crop clipped to 200 px
    assert small[0, 0] == pytest.approx(224 / 200, rel=1e-12)
    np.testing.assert_allclose(small @ np.array([149.5, 99.5, 1.0]), [111.5, 111.5, 1.0], atol=1e-9)


def _levels(x: torch.Tensor) -> np.ndarray:
    """Normalised input tensor -> intensity levels (0..255), to compare two of them."""
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    return ((x * std + mean) * 255).numpy()


@pytest.mark.parametrize("case", ["centre_crop", "zoom_inside", "zoom_past_corner", "rotated", "beside_image"])
def test_warp_to_tensor_resamples_as_warp_image(case):
    """The detector's one-step input equals Pillow's warp then normalisation to within one
    intensity level (Pillow rounds to uint8 in between), black past the image included."""
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    img[:, :5] = 255  # a bright edge: sampling past it must go black as Pillow's does
    maps = {
        "centre_crop": input_affine((160, 120), 64, 120),
        "zoom_inside": input_affine((160, 120), 48, 48, (80.3, 61.7)),
        "zoom_past_corner": input_affine((160, 120), 48, 48, (3.4, 117.2)),
        "rotated": random_affine(rng, (160, 120), (64, 64), 180.0, 10.0, (0.8, 1.2), (100, 100)),
        "beside_image": input_affine((160, 120), 32, 32, (-300.0, 40.0)),
    }
    A = maps[case]
    size = 48 if case.startswith("zoom") else 32 if case == "beside_image" else 64
    ref = images_to_tensor(warp_image(img, A, (size, size)))
    new = warp_to_tensor([img], [A], size)
    assert new.shape == ref.shape == (1, 3, size, size)
    assert np.abs(_levels(new) - _levels(ref)).max() <= 1.01
    if case == "zoom_past_corner":
        assert (_levels(new)[0, :, -4:, :] < 0.5).all()  # the rows below the image are black


def test_warp_to_tensor_batches_images_of_any_size():
    rng = np.random.default_rng(4)
    a = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (90, 70, 3), dtype=np.uint8)
    maps = [input_affine((160, 120), 32, 100), input_affine((70, 90), 32, 100)]
    x = warp_to_tensor([a, b], maps, 32)
    assert x.shape == (2, 3, 32, 32)
    np.testing.assert_allclose(x[1:], warp_to_tensor([b], maps[1:], 32), atol=1e-6)
    with pytest.raises(ValueError, match="uint8"):
        warp_to_tensor([a.astype(np.float32)], maps[:1], 32)
    with pytest.raises(ValueError, match="2 images but 1 maps"):
        warp_to_tensor([a, b], maps[:1], 32)


def test_multi_hypothesis_head_decodes_its_best_scored_rectangle():
    size = (192, 192)
    rects = _random_rects(np.random.default_rng(2), 3 * HYPOTHESES, size)
    hyps = encode_targets(rects, "rect_cossin_mh", size).reshape(3, HYPOTHESES, 6)
    assert encode_targets(rects, "rect_cossin_mh", size).shape == (3 * HYPOTHESES, 6)
    assert output_dim("rect_cossin_mh") == HYPOTHESES * 7
    scores = np.array([[0.0, 3.0, 1.0, -1.0], [5.0, 0.0, 0.0, 0.0], [-2.0, -3.0, -1.0, -0.5]])[:, :HYPOTHESES]
    out = np.concatenate([hyps.reshape(3, -1), scores], axis=1)
    back = decode_outputs(out, "rect_cossin_mh", size)
    best = np.argmax(scores, axis=1)
    expected = GraspRects(rects.array.reshape(3, HYPOTHESES, 5)[np.arange(3), best])
    assert back.allclose(expected, atol=1e-3)
    got_rects, got_scores = split_hypotheses(torch.as_tensor(out))
    assert got_rects.shape == (3, HYPOTHESES, 6) and torch.equal(got_scores, torch.as_tensor(scores))
    with pytest.raises(ValueError, match=r"\(N, 28\)"):
        decode_outputs(out[:, :-1], "rect_cossin_mh", size)
