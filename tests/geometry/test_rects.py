"""Tests of GraspRects: corner conversion, angle wrapping, containers, affine maps, crops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fvitgrasp.geometry.rects import GraspRects, as_affine3x3, wrap_angle


def random_rects(rng: np.random.Generator, n: int) -> GraspRects:
    arr = np.column_stack(
        [
            rng.uniform(-50, 700, n),
            rng.uniform(-50, 500, n),
            rng.uniform(-np.pi / 2, np.pi / 2, n),
            rng.uniform(1, 120, n),
            rng.uniform(1, 60, n),
        ]
    )
    return GraspRects(arr)


def rotation_about(phi: float, c: tuple[float, float]) -> np.ndarray:
    cos, sin = math.cos(phi), math.sin(phi)
    R = np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])
    T = np.array([[1.0, 0.0, c[0]], [0.0, 1.0, c[1]], [0.0, 0.0, 1.0]])
    Tinv = np.array([[1.0, 0.0, -c[0]], [0.0, 1.0, -c[1]], [0.0, 0.0, 1.0]])
    return T @ R @ Tinv


def same_up_to_half_turn(c1: np.ndarray, c2: np.ndarray, atol: float = 1e-9) -> bool:
    """Corners equal, or equal after the cyclic shift by 2 that a theta + pi relabelling makes."""
    return np.allclose(c1, c2, atol=atol) or np.allclose(c1, np.roll(c2, 2, axis=-2), atol=atol)


# ------------------------------------------------------------------ corners <-> parameters


def test_first_rectangle_of_pcd0100cpos_by_hand():
    # pcd0100cpos.txt, lines 1-4: (253, 319.7), (309, 324), (307, 350), (251, 345.7).
    # centre: x = (253 + 309 + 307 + 251) / 4 = 1120 / 4 = 280
    #         y = (319.7 + 324 + 350 + 345.7) / 4 = 1339.4 / 4 = 334.85
    # closing edge c1 - c0 = (56, 4.3), and c2 - c3 = (56, 4.3): the same vector, so
    #   theta = atan2(4.3, 56) = atan(0.076786) = 0.076635 rad = 4.391 deg
    #   w = sqrt(56^2 + 4.3^2) = sqrt(3136 + 18.49) = sqrt(3154.49) = 56.1649
    # jaw edge c2 - c1 = (-2, 26), and c3 - c0 = (-2, 26):
    #   h = sqrt(4 + 676) = sqrt(680) = 26.0768
    corners = np.array([[253, 319.7], [309, 324], [307, 350], [251, 345.7]])
    r = GraspRects.from_corners(corners)
    assert len(r) == 1
    assert r.cx[0] == pytest.approx(280.0, abs=1e-12)
    assert r.cy[0] == pytest.approx(334.85, abs=1e-12)
    assert r.theta[0] == pytest.approx(math.atan2(4.3, 56.0), abs=1e-12)
    assert r.theta[0] == pytest.approx(0.076635, abs=1e-6)
    assert math.degrees(r.theta[0]) == pytest.approx(4.391, abs=1e-3)
    assert r.w[0] == pytest.approx(math.sqrt(3154.49), abs=1e-12)
    assert r.w[0] == pytest.approx(56.1649, abs=1e-4)
    assert r.h[0] == pytest.approx(math.sqrt(680.0), abs=1e-12)
    assert r.h[0] == pytest.approx(26.0768, abs=1e-4)


def test_corners_of_an_axis_aligned_rectangle_in_cornell_order():
    r = GraspRects([10.0, 20.0, 0.0, 8.0, 4.0])
    expected = np.array([[6.0, 18.0], [14.0, 18.0], [14.0, 22.0], [6.0, 22.0]])
    np.testing.assert_allclose(r.corners()[0], expected, atol=1e-12)
    # first edge = closing direction, of length w
    e01 = r.corners()[0, 1] - r.corners()[0, 0]
    assert np.allclose(e01, [8.0, 0.0])


def test_round_trip_rects_corners_rects_random_including_wrap():
    rng = np.random.default_rng(0)
    r = random_rects(rng, 500)
    # angles at and near the wrap point, on both sides
    edge = np.array([-np.pi / 2, np.pi / 2 - 1e-12, np.pi / 2, -np.pi / 2 + 1e-12, 0.0])
    extra = np.column_stack([np.full(5, 100.0), np.full(5, 50.0), edge, np.full(5, 30.0), np.full(5, 10.0)])
    r = GraspRects.concat([r, GraspRects(extra)])
    back = GraspRects.from_corners(r.corners())
    assert back.allclose(r, atol=1e-9)
    assert np.all(back.theta >= -np.pi / 2) and np.all(back.theta < np.pi / 2)


def test_round_trip_corners_rects_corners_up_to_half_turn():
    rng = np.random.default_rng(1)
    r = random_rects(rng, 200)
    # relabel half the rectangles by theta + pi: same rectangle, corners start at corner 2
    arr = r.array.copy()
    arr[::2, 2] += np.pi
    corners = GraspRects(arr).corners()
    again = GraspRects.from_corners(corners).corners()
    for c1, c2 in zip(corners, again):
        assert same_up_to_half_turn(c1, c2)


def test_from_corners_accepts_either_winding():
    # pcd0100cpos.txt's second rectangle turns the other way (c2 - c1 points up).
    cw = np.array([[253, 319.7], [309, 324], [307, 350], [251, 345.7]])
    ccw = cw[[1, 0, 3, 2]]  # same polygon, closing edge walked backwards, other winding
    a, b = GraspRects.from_corners(cw), GraspRects.from_corners(ccw)
    assert a.allclose(b, atol=1e-12)


def test_from_corners_averages_opposite_edges_of_a_noisy_quadrilateral():
    c = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 6.0]])
    r = GraspRects.from_corners(c)
    # w: (|c1-c0| + |c2-c3|) / 2 = (10 + sqrt(100 + 4)) / 2 ; h: (4 + 6) / 2 = 5
    assert r.w[0] == pytest.approx((10 + math.sqrt(104)) / 2)
    assert r.h[0] == pytest.approx(5.0)
    # u = ((10, 0) + (10, -2)) / 2 = (10, -1)
    assert r.theta[0] == pytest.approx(math.atan2(-1, 10))
    assert r.cx[0] == pytest.approx(5.0) and r.cy[0] == pytest.approx(2.5)


# ------------------------------------------------------------------ angle wrapping


@pytest.mark.parametrize(
    "theta, expected",
    [
        (0.0, 0.0),
        (np.pi / 2, -np.pi / 2),
        (-np.pi / 2, -np.pi / 2),
        (3 * np.pi / 4, -np.pi / 4),
        (-3 * np.pi / 4, np.pi / 4),
        (np.pi, 0.0),
        (-1e-20, -1e-20),
        (5 * np.pi + 0.1, 0.1),
    ],
)
def test_wrap_angle(theta, expected):
    got = float(wrap_angle(theta))
    assert got == pytest.approx(expected, abs=1e-12)
    assert -np.pi / 2 <= got < np.pi / 2


def test_constructor_wraps_theta_and_the_rectangle_is_unchanged():
    r1 = GraspRects([5.0, 6.0, np.radians(100.0), 20.0, 10.0])
    assert math.degrees(r1.theta[0]) == pytest.approx(-80.0)
    r2 = GraspRects([5.0, 6.0, np.radians(-80.0), 20.0, 10.0])
    assert same_up_to_half_turn(r1.corners()[0], r2.corners()[0])


# ------------------------------------------------------------------ container behaviour


def test_container_indexing_and_fields():
    rng = np.random.default_rng(2)
    r = random_rects(rng, 6)
    assert len(r) == 6
    assert r.array.shape == (6, 5)
    np.testing.assert_array_equal(r.centers, r.array[:, :2])
    np.testing.assert_array_equal(r.w, r.array[:, 3])
    assert len(r[2]) == 1 and np.array_equal(r[2].array[0], r.array[2])
    assert np.array_equal(r[-1].array[0], r.array[5])
    assert len(r[1:4]) == 3
    mask = np.array([True, False, True, False, False, True])
    assert np.array_equal(r[mask].array, r.array[mask])
    assert np.array_equal(r[np.array([5, 0])].array, r.array[[5, 0]])
    assert len(r[[]]) == 0
    with pytest.raises(IndexError):
        r[6]
    with pytest.raises(IndexError):
        r[np.array([True, False])]
    assert [len(x) for x in r] == [1] * 6


def test_empty_and_concat():
    e = GraspRects.empty()
    assert len(e) == 0 and e.array.shape == (0, 5)
    assert e.corners().shape == (0, 4, 2)
    assert len(GraspRects.concat([])) == 0
    a = GraspRects([1, 2, 0.1, 3, 4])
    b = GraspRects([[5, 6, 0.2, 7, 8], [9, 10, 0.3, 11, 12]])
    c = GraspRects.concat([a, e, b])
    assert len(c) == 3
    np.testing.assert_allclose(c.cx, [1, 5, 9])


def test_array_is_a_read_only_copy():
    src = np.array([[1.0, 2.0, 0.0, 3.0, 4.0]])
    r = GraspRects(src)
    src[0, 0] = 99.0
    assert r.cx[0] == 1.0
    with pytest.raises(ValueError):
        r.array[0, 0] = 5.0


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((3, 4)), "(N, 5)"),
        (np.zeros((2, 5, 1)), "(N, 5)"),
        ([[1, 2, np.nan, 3, 4]], "NaN"),
        ([[1, 2, 0, -3, 4]], "w=-3.0"),
        ([[1, 2, 0, 3, 4], [1, 2]], "array of numbers"),  # ragged rows
        ("abc", "array of numbers"),
    ],
)
def test_bad_arrays_are_clear_errors(bad, words):
    with pytest.raises(ValueError, match=None) as info:
        GraspRects(bad)
    assert words in str(info.value)


def test_from_corners_rejects_wrong_shape():
    with pytest.raises(ValueError, match=r"\(N, 4, 2\)"):
        GraspRects.from_corners(np.zeros((2, 3, 2)))


def test_polygons_have_the_rectangle_area():
    rng = np.random.default_rng(3)
    r = random_rects(rng, 20)
    areas = np.array([p.area for p in r.polygons()])
    np.testing.assert_allclose(areas, r.w * r.h, rtol=1e-9)
    np.testing.assert_allclose(r.areas(), r.w * r.h)


# ------------------------------------------------------------------ affine maps


def test_rotation_about_a_point():
    rng = np.random.default_rng(4)
    r = random_rects(rng, 50)
    phi = np.radians(37.0)
    A = rotation_about(phi, (320.0, 240.0))
    t = r.transformed(A)
    expected_centers = (r.centers - [320.0, 240.0]) @ np.array(
        [[math.cos(phi), math.sin(phi)], [-math.sin(phi), math.cos(phi)]]
    ) + [320.0, 240.0]
    np.testing.assert_allclose(t.centers, expected_centers, atol=1e-9)
    np.testing.assert_allclose(t.w, r.w, atol=1e-9)
    np.testing.assert_allclose(t.h, r.h, atol=1e-9)
    expected = GraspRects(np.column_stack([expected_centers, r.theta + phi, r.w, r.h]))
    assert t.allclose(expected, atol=1e-9)


def test_uniform_scale_and_translation_and_2x3_form():
    r = GraspRects([[100.0, 50.0, 0.3, 40.0, 20.0], [10.0, 20.0, -1.2, 8.0, 2.0]])
    A = np.array([[2.5, 0.0, 7.0], [0.0, 2.5, -3.0]])
    t = r.transformed(A)
    np.testing.assert_allclose(t.centers, r.centers * 2.5 + [7.0, -3.0])
    np.testing.assert_allclose(t.theta, r.theta, atol=1e-12)
    np.testing.assert_allclose(t.w, r.w * 2.5)
    np.testing.assert_allclose(t.h, r.h * 2.5)
    assert t.allclose(r.transformed(as_affine3x3(A)))


def test_horizontal_flip_mirrors_the_angle():
    r = GraspRects([[100.0, 50.0, 0.3, 40.0, 20.0]])
    flip = np.array([[-1.0, 0.0, 639.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    t = r.transformed(flip)
    assert t.cx[0] == pytest.approx(539.0) and t.cy[0] == pytest.approx(50.0)
    assert t.theta[0] == pytest.approx(-0.3)
    assert t.w[0] == pytest.approx(40.0) and t.h[0] == pytest.approx(20.0)


def test_composition_of_similarities_matches_the_product_map():
    rng = np.random.default_rng(5)
    r = random_rects(rng, 30)
    A = rotation_about(0.7, (10.0, -4.0)) @ np.diag([1.3, 1.3, 1.0])
    B = rotation_about(-2.1, (300.0, 200.0))
    assert r.transformed(A).transformed(B).allclose(r.transformed(B @ A), atol=1e-8)


def test_non_uniform_scale_keeps_the_closing_edge_and_jaw_length():
    # Axis-aligned: exact, w scales by sx and h by sy.
    r = GraspRects([[10.0, 20.0, 0.0, 8.0, 4.0]])
    S = np.diag([2.0, 0.5, 1.0])
    t = r.transformed(S)
    np.testing.assert_allclose(t.array, [[20.0, 10.0, 0.0, 16.0, 2.0]], atol=1e-12)
    # Rotated by 45 deg: the image is a parallelogram; centre and closing edge are exact.
    r = GraspRects([[0.0, 0.0, np.pi / 4, 10.0, 4.0]])
    t = r.transformed(S)
    u = np.array([math.cos(np.pi / 4), math.sin(np.pi / 4)]) * 10.0
    Su = np.array([2.0, 0.5]) * u
    v = np.array([-math.sin(np.pi / 4), math.cos(np.pi / 4)]) * 4.0
    Sv = np.array([2.0, 0.5]) * v
    assert t.theta[0] == pytest.approx(math.atan2(Su[1], Su[0]))
    assert t.w[0] == pytest.approx(np.linalg.norm(Su))
    assert t.h[0] == pytest.approx(np.linalg.norm(Sv))
    np.testing.assert_allclose(t.centers, [[0.0, 0.0]], atol=1e-12)


def test_projective_or_misshaped_maps_are_rejected():
    r = GraspRects([[1.0, 2.0, 0.0, 3.0, 4.0]])
    with pytest.raises(ValueError, match="last row"):
        r.transformed(np.array([[1, 0, 0], [0, 1, 0], [0.1, 0, 1.0]]))
    with pytest.raises(ValueError, match=r"\(2, 3\) or \(3, 3\)"):
        r.transformed(np.eye(2))


# ------------------------------------------------------------------ crops


def test_crop_translates_and_drops_rectangles_whose_centre_leaves():
    r = GraspRects(
        [
            [150.0, 120.0, 0.0, 40.0, 10.0],  # inside the crop
            [105.0, 120.0, 0.0, 40.0, 10.0],  # centre inside, sticks out on the left
            [90.0, 120.0, 0.0, 10.0, 10.0],  # centre outside
        ]
    )
    c = r.cropped(100, 100, 200, 100)
    assert len(c) == 2
    np.testing.assert_allclose(c.centers, [[50.0, 20.0], [5.0, 20.0]])
    np.testing.assert_allclose(c.w, [40.0, 40.0])  # not clipped
    inside = r.cropped(100, 100, 200, 100, keep="inside")
    assert len(inside) == 1 and inside.cx[0] == pytest.approx(50.0)
    assert len(r.cropped(100, 100, 200, 100, keep="all")) == 3
    with pytest.raises(ValueError, match="keep"):
        r.frame_mask((10, 10), keep="most")  # type: ignore[arg-type]


def test_frame_mask_boundary_is_the_pixel_edge():
    r = GraspRects([[-0.5, 0.0, 0.0, 1.0, 1.0], [-0.51, 0.0, 0.0, 1.0, 1.0], [9.5, 9.5, 0.0, 1.0, 1.0]])
    np.testing.assert_array_equal(r.frame_mask((10, 10)), [True, False, True])
