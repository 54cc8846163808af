"""The rectangle metric of the Cornell grasp literature: the one place it is defined.

A predicted rectangle is a correct grasp when, for at least one ground-truth positive
rectangle,

- the difference of their closing-direction angles, taken modulo pi (a grasp turned by pi is
  the same grasp), is strictly below ``angle_threshold_deg`` (30 degrees), **and**
- their Jaccard index (intersection over union of the exact rectangle polygons, not a
  raster of rounded corners) is strictly above ``iou_threshold`` (0.25).

Both conditions must hold for the *same* ground truth. Everything is vectorised over many
predictions and many ground truths: polygons are built once per container and shapely 2's
array functions compute the intersections of all pairs whose bounding circles overlap
(pairs that cannot touch are 0 without a polygon operation).
"""

from __future__ import annotations

import numpy as np
import shapely

from fvitgrasp.geometry.rects import GraspRects

__all__ = ["iou_matrix", "angle_difference", "grasp_success", "DEFAULT_IOU", "DEFAULT_ANGLE_DEG"]

DEFAULT_IOU = 0.25
DEFAULT_ANGLE_DEG = 30.0


def _check(rects: GraspRects, name: str) -> None:
    if not isinstance(rects, GraspRects):
        raise TypeError(f"{name} must be a GraspRects, found {type(rects).__name__}")


def iou_matrix(a: GraspRects, b: GraspRects) -> np.ndarray:
    """Exact polygon IoU of every rectangle of ``a`` with every rectangle of ``b``: ``(Na, Nb)``.

    Pairs of zero-area rectangles (union 0) have IoU 0.
    """
    _check(a, "a")
    _check(b, "b")
    out = np.zeros((len(a), len(b)), dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return out
    # Prefilter: two rectangles can only meet when their centres are closer than the sum of
    # their half-diagonals.
    radius_a = 0.5 * np.hypot(a.w, a.h)
    radius_b = 0.5 * np.hypot(b.w, b.h)
    dist = np.linalg.norm(a.centers[:, None, :] - b.centers[None, :, :], axis=2)
    ia, ib = np.nonzero(dist <= radius_a[:, None] + radius_b[None, :])
    if ia.size == 0:
        return out
    poly_a, poly_b = a.polygon_array(), b.polygon_array()
    inter = shapely.area(shapely.intersection(poly_a[ia], poly_b[ib]))
    union = a.areas()[ia] + b.areas()[ib] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    out[ia, ib] = np.clip(iou, 0.0, 1.0)
    return out


def angle_difference(a: GraspRects, b: GraspRects) -> np.ndarray:
    """Angle between closing directions, modulo pi, for every pair: ``(Na, Nb)`` in ``[0, pi/2]``.

    E.g. 89 degrees and -89 degrees are 2 degrees apart, not 178.
    """
    _check(a, "a")
    _check(b, "b")
    d = np.mod(np.abs(a.theta[:, None] - b.theta[None, :]), np.pi)
    return np.minimum(d, np.pi - d)


def grasp_success(
    pred: GraspRects,
    gt: GraspRects,
    iou_threshold: float = DEFAULT_IOU,
    angle_threshold_deg: float = DEFAULT_ANGLE_DEG,
) -> np.ndarray:
    """For each predicted rectangle, whether it is a correct grasp: ``(Npred,)`` bool.

    Correct iff some ground-truth rectangle has ``angle_difference < angle_threshold_deg``
    **and** ``iou > iou_threshold`` (both strict). With no ground truth, nothing is correct.
    """
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], found {iou_threshold}")
    if not 0.0 < angle_threshold_deg <= 90.0:
        raise ValueError(f"angle_threshold_deg must be in (0, 90], found {angle_threshold_deg}")
    _check(pred, "pred")
    _check(gt, "gt")
    if len(pred) == 0 or len(gt) == 0:
        return np.zeros(len(pred), dtype=bool)
    close_angle = angle_difference(pred, gt) < np.radians(angle_threshold_deg)
    iou = iou_matrix(pred, gt)
    return np.any(close_angle & (iou > iou_threshold), axis=1)
