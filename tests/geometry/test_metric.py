"""Tests of the rectangle metric, with the expected numbers worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fvitgrasp.geometry.metric import angle_difference, grasp_success, iou_matrix
from fvitgrasp.geometry.rects import GraspRects


def rect(cx, cy, theta_deg, w, h) -> GraspRects:
    return GraspRects([cx, cy, math.radians(theta_deg), w, h])


def square_rotated_iou(theta_deg: float) -> float:
    """IoU of a square and the same square turned by theta about its centre, by hand.

    The intersection is an octagon circumscribed about the inscribed circle (radius a, the
    half-side). Its 8 sides' normals are 0, theta, 90, 90 + theta, ... deg, so the gaps
    between consecutive normals alternate theta and 90 - theta; a vertex between normals a
    gap g apart adds a^2 tan(g / 2). Area = 4 a^2 (tan(theta/2) + tan((90 - theta)/2))
    (theta = 0 gives 4 a^2, the square). IoU = area / (2 (2a)^2 - area).
    """
    t = math.radians(theta_deg)
    a = 1.0
    inter = 4 * a * a * (math.tan(t / 2) + math.tan((math.pi / 2 - t) / 2))
    return inter / (2 * (2 * a) ** 2 - inter)


def test_identical_rectangles_have_iou_one_and_succeed():
    r = rect(320, 240, 17, 60, 25)
    assert iou_matrix(r, r)[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert angle_difference(r, r)[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert grasp_success(r, r).tolist() == [True]


def test_square_rotated_by_29_and_31_degrees():
    # Hand numbers: tan(14.5 deg) + tan(30.5 deg) = 0.25862 + 0.58905 = 0.84767,
    # intersection 3.39068 of 4, union 8 - 3.39068 = 4.60932, IoU = 0.73561;
    # 31 deg: tan(15.5) + tan(29.5) = 0.27733 + 0.56577 = 0.84310 -> IoU 3.37239 / 4.62761 = 0.72875.
    gt = rect(100, 100, 0, 2, 2)
    p29 = rect(100, 100, 29, 2, 2)
    p31 = rect(100, 100, 31, 2, 2)
    assert square_rotated_iou(29) == pytest.approx(0.73561, abs=1e-5)
    assert square_rotated_iou(31) == pytest.approx(0.72875, abs=1e-5)
    assert iou_matrix(p29, gt)[0, 0] == pytest.approx(square_rotated_iou(29), abs=1e-9)
    assert iou_matrix(p31, gt)[0, 0] == pytest.approx(square_rotated_iou(31), abs=1e-9)
    # both overlap far above 0.25: the angle alone decides
    assert grasp_success(p29, gt).tolist() == [True]
    assert grasp_success(p31, gt).tolist() == [False]
    # the threshold is a parameter
    assert grasp_success(p31, gt, angle_threshold_deg=32.0).tolist() == [True]


def test_long_rectangle_rotated_by_29_degrees_scaled_up():
    # the metric does not depend on the scale of the picture
    gt = rect(300, 200, 0, 200, 200)
    p = rect(300, 200, -29, 200, 200)
    assert iou_matrix(p, gt)[0, 0] == pytest.approx(square_rotated_iou(29), abs=1e-9)


def test_angle_wrap_at_plus_minus_90_degrees():
    a = rect(50, 50, 89, 40, 20)
    b = rect(50, 50, -89, 40, 20)
    assert math.degrees(angle_difference(a, b)[0, 0]) == pytest.approx(2.0, abs=1e-9)
    assert math.degrees(angle_difference(b, a)[0, 0]) == pytest.approx(2.0, abs=1e-9)
    assert grasp_success(a, b).tolist() == [True]
    # 60 deg and -60 deg are 60 apart (not 120): modulo pi, then the shorter way round
    c, d = rect(0, 0, 60, 4, 2), rect(0, 0, -60, 4, 2)
    assert math.degrees(angle_difference(c, d)[0, 0]) == pytest.approx(60.0, abs=1e-9)
    # the largest possible difference is 90 deg
    e, f = rect(0, 0, 0, 4, 2), rect(0, 0, 90, 4, 2)
    assert math.degrees(angle_difference(e, f)[0, 0]) == pytest.approx(90.0, abs=1e-9)


def test_half_overlapping_along_the_width_has_iou_one_third():
    # a covers x in [0, 10], b covers x in [5, 15], both y in [0, 10]:
    # intersection 5 * 10 = 50, union 100 + 100 - 50 = 150, IoU = 1/3
    a = rect(5, 5, 0, 10, 10)
    b = rect(10, 5, 0, 10, 10)
    assert iou_matrix(a, b)[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    # the same pair turned together by 40 deg about (5, 5) keeps IoU 1/3
    phi = math.radians(40)
    bx = 5 + 5 * math.cos(phi)
    by = 5 + 5 * math.sin(phi)
    a2, b2 = rect(5, 5, 40, 10, 10), rect(bx, by, 40, 10, 10)
    assert iou_matrix(a2, b2)[0, 0] == pytest.approx(1 / 3, abs=1e-9)


def test_iou_exactly_at_the_threshold_is_a_failure():
    # a covers x in [0, 10], b covers x in [6, 16]: intersection 4 * 10 = 40,
    # union 200 - 40 = 160, IoU = 40 / 160 = 0.25 exactly (all numbers exact in binary)
    a = rect(5, 5, 0, 10, 10)
    b = rect(11, 5, 0, 10, 10)
    assert iou_matrix(a, b)[0, 0] == 0.25
    assert grasp_success(b, a).tolist() == [False]  # 0.25 is not > 0.25
    assert grasp_success(b, a, iou_threshold=0.24).tolist() == [True]


def test_disjoint_rectangles_have_iou_zero():
    a = rect(0, 0, 0, 10, 10)
    b = rect(100, 0, 0, 10, 10)
    touching = rect(10, 0, 0, 10, 10)
    assert iou_matrix(a, b)[0, 0] == 0.0
    assert iou_matrix(a, touching)[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_both_conditions_must_hold_for_the_same_ground_truth():
    pred = rect(0, 0, 0, 10, 10)
    gt_overlap_wrong_angle = rect(0, 0, 45, 10, 10)  # IoU high, angle 45
    gt_right_angle_far = rect(500, 0, 0, 10, 10)  # angle 0, IoU 0
    gts = GraspRects.concat([gt_overlap_wrong_angle, gt_right_angle_far])
    assert iou_matrix(pred, gts)[0, 0] > 0.25
    assert grasp_success(pred, gts).tolist() == [False]


def test_many_predictions_by_many_ground_truths_match_a_pairwise_loop():
    rng = np.random.default_rng(7)

    def random(n):
        return GraspRects(
            np.column_stack(
                [
                    rng.uniform(100, 160, n),
                    rng.uniform(100, 160, n),
                    rng.uniform(-np.pi / 2, np.pi / 2, n),
                    rng.uniform(5, 60, n),
                    rng.uniform(5, 30, n),
                ]
            )
        )

    pred, gt = random(50), random(30)
    iou = iou_matrix(pred, gt)
    ang = angle_difference(pred, gt)
    ok = grasp_success(pred, gt)
    assert iou.shape == (50, 30) and ang.shape == (50, 30) and ok.shape == (50,)
    assert ok.dtype == bool
    pp, gp = pred.polygons(), gt.polygons()
    for i in range(50):
        for j in range(30):
            inter = pp[i].intersection(gp[j]).area
            assert iou[i, j] == pytest.approx(inter / (pp[i].area + gp[j].area - inter), abs=1e-9)
    assert np.all((ang >= 0) & (ang <= np.pi / 2))
    expected = np.any((ang < math.radians(30)) & (iou > 0.25), axis=1)
    np.testing.assert_array_equal(ok, expected)
    assert 0 < ok.sum() < 50  # the random case exercises both outcomes
    np.testing.assert_allclose(iou_matrix(gt, pred), iou.T, atol=1e-12)


def test_empty_inputs():
    r = rect(0, 0, 0, 10, 10)
    e = GraspRects.empty()
    assert iou_matrix(e, r).shape == (0, 1)
    assert iou_matrix(r, e).shape == (1, 0)
    assert grasp_success(r, e).tolist() == [False]
    assert grasp_success(e, r).shape == (0,)


def test_zero_area_rectangles_have_iou_zero():
    flat = rect(0, 0, 0, 10, 0)
    assert iou_matrix(flat, flat)[0, 0] == 0.0


def test_bad_thresholds_and_types():
    r = rect(0, 0, 0, 10, 10)
    with pytest.raises(ValueError, match="iou_threshold"):
        grasp_success(r, r, iou_threshold=1.5)
    with pytest.raises(ValueError, match="angle_threshold_deg"):
        grasp_success(r, r, angle_threshold_deg=0.0)
    with pytest.raises(TypeError, match="GraspRects"):
        iou_matrix(np.zeros((1, 5)), r)  # type: ignore[arg-type]
