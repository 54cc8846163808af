"""Tests of the joint affine augmentation: image and rectangles move together."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from fvitgrasp.data.augment import (
    apply_affine,
    center_crop_affine,
    random_affine,
    rotation,
    scaling,
    translation,
    warp_image,
)
from fvitgrasp.geometry.rects import GraspRects, apply_affine_to_points


def pixel_mask(rects: GraspRects, size: tuple[int, int]) -> np.ndarray:
    """Pixels (H, W) whose centres lie inside any of the rectangles."""
    w, h = size
    ys, xs = np.mgrid[0:h, 0:w]
    mask = np.zeros((h, w), dtype=bool)
    for poly in rects.polygons():
        mask |= shapely.contains_xy(poly, xs, ys)
    return mask


def grown(rects: GraspRects, margin: float) -> GraspRects:
    """The rectangles with each side moved outwards by ``margin`` pixels (inwards if < 0)."""
    a = rects.array.copy()
    a[:, 3] = np.maximum(a[:, 3] + 2 * margin, 0)
    a[:, 4] = np.maximum(a[:, 4] + 2 * margin, 0)
    return GraspRects(a)


@pytest.mark.parametrize("seed", range(6))
def test_transformed_rectangle_covers_the_same_pixels_of_the_transformed_image(seed):
    size_in, size_out = (200, 160), (128, 128)
    rect = GraspRects([95.0, 78.0, math.radians(25.0), 60.0, 24.0])
    image = np.zeros((size_in[1], size_in[0], 3), dtype=np.uint8)
    image[pixel_mask(rect, size_in)] = (255, 255, 255)

    rng = np.random.default_rng(seed)
    A = random_affine(rng, size_in, size_out, max_rotation_deg=180, max_translation_px=10, zoom_range=(0.8, 1.3))
    warped, mapped = apply_affine(image, rect, A, size_out)
    assert warped.shape == (128, 128, 3) and len(mapped) == 1
    gray = warped[..., 0].astype(float)

    # interior (1.5 output px in from each side) is fully painted
    inner = pixel_mask(grown(mapped, -1.5), size_out)
    assert inner.sum() > 100
    assert gray[inner].min() > 200
    # outside (1.5 px beyond each side) is unpainted
    outer = ~pixel_mask(grown(mapped, 1.5), size_out)
    assert gray[outer].max() < 30
    # and the painted area matches the rectangle's area in output pixels (scale^2)
    scale = math.sqrt(abs(np.linalg.det(A[:2, :2])))
    painted = (gray > 127).sum()
    assert painted == pytest.approx(mapped.areas()[0], rel=0.08)
    assert mapped.areas()[0] == pytest.approx(rect.areas()[0] * scale**2, rel=1e-9)


def test_warp_image_moves_a_pixel_where_the_map_sends_it():
    image = np.zeros((20, 30), dtype=np.uint8)
    image[5, 7] = 255  # pixel centre (x=7, y=5)
    A = translation(10.0, 4.0) @ rotation(math.pi / 2)  # (7, 5) -> (-5, 7) -> (5, 11)
    out = warp_image(image, A, (30, 20))
    assert tuple(np.argwhere(out == out.max())[0]) == (11, 5)
    assert out.max() >= 250  # cos(pi/2) is 6e-17, not 0: a hair of bilinear spread
    doubled = warp_image(image.astype(np.float32), scaling(2.0), (60, 40))
    # (7, 5) -> (14, 10): a 2x bilinear upsampling spreads the pixel over a 2x2 block
    # centred there, i.e. output pixels 13..15 x 9..11 with the peak weight at the centre
    assert doubled.dtype == np.float32
    assert doubled[10, 14] == pytest.approx(doubled.max())
    assert doubled[10, 14] > 0.5 * 255


def test_center_crop_sends_the_crop_window_to_the_output_frame():
    A = center_crop_affine((640, 480), (300, 300), (224, 224))
    # crop window: x in [319.5 - 150, 319.5 + 150], y in [239.5 - 150, 239.5 + 150]
    corners_in = np.array([[169.5, 89.5], [469.5, 389.5], [319.5, 239.5]])
    np.testing.assert_allclose(
        apply_affine_to_points(A, corners_in), [[-0.5, -0.5], [223.5, 223.5], [111.5, 111.5]], atol=1e-9
    )
    # the image content follows: a crop of a ramp is the ramp's middle
    ramp = np.tile(np.arange(640, dtype=np.float32), (480, 1))
    out = warp_image(ramp, center_crop_affine((640, 480), (224, 224), (224, 224)), (224, 224))
    np.testing.assert_allclose(out[100], np.arange(208, 432), atol=1e-3)


def test_center_crop_ignores_labels_and_random_affine_without_jitter_equals_it():
    rng = np.random.default_rng(0)
    A = random_affine(rng, (640, 480), (224, 224), max_rotation_deg=0, max_translation_px=0,
                      zoom_range=(1.0, 1.0), crop_size=(320, 320))  # fmt: skip
    np.testing.assert_allclose(A, center_crop_affine((640, 480), (320, 320), (224, 224)), atol=1e-12)
    # default crop: the largest centred crop of the output's aspect ratio (480 x 480 here)
    A = random_affine(rng, (640, 480), (224, 224), max_rotation_deg=0)
    np.testing.assert_allclose(A, center_crop_affine((640, 480), (480, 480), (224, 224)), atol=1e-12)


def test_random_affine_is_reproducible_and_rotates_about_the_crop_centre():
    a = random_affine(np.random.default_rng(5), (224, 224), (224, 224), 30, 0, (1.0, 1.0))
    b = random_affine(np.random.default_rng(5), (224, 224), (224, 224), 30, 0, (1.0, 1.0))
    c = random_affine(np.random.default_rng(6), (224, 224), (224, 224), 30, 0, (1.0, 1.0))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    centre = np.array([[111.5, 111.5]])
    np.testing.assert_allclose(apply_affine_to_points(a, centre), centre, atol=1e-9)
    angle = math.degrees(math.atan2(a[1, 0], a[0, 0]))
    assert -30 <= angle <= 30 and abs(angle) > 1e-6


def test_random_affine_ranges():
    rng = np.random.default_rng(1)
    for _ in range(50):
        A = random_affine(rng, (100, 100), (50, 50), max_rotation_deg=10, max_translation_px=5, zoom_range=(0.9, 1.1))
        zoom = math.sqrt(np.linalg.det(A[:2, :2])) / 0.5
        assert 0.9 - 1e-9 <= zoom <= 1.1 + 1e-9
        # the source point that lands on the output centre is within 5 px of the image centre
        src = apply_affine_to_points(np.linalg.inv(A), np.array([[24.5, 24.5]]))[0]
        assert np.all(np.abs(src - 49.5) <= 5 + 1e-9)


def test_apply_affine_drops_rectangles_whose_centre_leaves_the_output():
    image = np.zeros((100, 100, 3), dtype=np.uint8)
    rects = GraspRects([[50.0, 50.0, 0.0, 10.0, 5.0], [5.0, 50.0, 0.0, 10.0, 5.0]])
    A = center_crop_affine((100, 100), (60, 60), (60, 60))  # keeps x in [19.5, 79.5]
    _, kept = apply_affine(image, rects, A, (60, 60))
    assert len(kept) == 1 and kept.cx[0] == pytest.approx(30.0)
    _, every = apply_affine(image, rects, A, (60, 60), keep="all")
    assert len(every) == 2


def test_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="zoom_range"):
        random_affine(rng, (10, 10), (10, 10), zoom_range=(1.2, 1.0))
    with pytest.raises(ValueError, match="out_size"):
        center_crop_affine((10, 10), (5, 5), (0, 5))
    with pytest.raises(ValueError, match="image must be"):
        warp_image(np.zeros((4, 4, 2), np.uint8), np.eye(3), (4, 4))


def test_a_crop_about_a_point_puts_that_point_at_the_output_centre():
    A = center_crop_affine((640, 480), (128, 128), (64, 64), centre=(100.0, 400.0))
    np.testing.assert_allclose(apply_affine_to_points(A, np.array([[100.0, 400.0], [164.0, 400.0]])),
                               [[31.5, 31.5], [63.5, 31.5]], atol=1e-9)  # half a crop right: the edge
    rng = np.random.default_rng(0)
    B = random_affine(rng, (640, 480), (64, 64), max_rotation_deg=0, max_translation_px=0,
                      crop_size=(128, 128), centre=(100.0, 400.0))
    np.testing.assert_allclose(B, A, atol=1e-12)
    with pytest.raises(ValueError, match="centre must be"):
        center_crop_affine((640, 480), (128, 128), (64, 64), centre=(1.0, float("nan")))
