"""The hybrid method's pieces: a learned detector says *where* to grasp, geometry says *how*.

A :class:`GraspPredictor` (any object with ``predict(rgb) -> GraspRects`` or corners; in
practice :class:`fvitgrasp.inference.GraspDetector`, which the CLI builds and passes in, so
``sim`` never imports torch) looks at the source camera's RGB image. Its best rectangle,
grown by a margin (:func:`region_corners`), is the region whose depth pixels
:class:`fvitgrasp.sim.proposers.HybridProposer` lifts into the world (between the bin's
floor and a little above its rim) and searches for antipodal grasps; with too few points there it searches the
whole bin instead.

Process order matters: load the detector (import torch / torchvision) *before* the first
VTK render in the process. Importing torchvision after Drake's VTK renderer has drawn (with
Mesa's llvmpipe) crashed the interpreter here (segmentation fault while triton loads; both
bring an LLVM). ``fvitgrasp simulate --method hybrid`` loads the detector first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from fvitgrasp.geometry.rects import GraspRects

__all__ = ["GraspPredictor", "HybridSettings", "as_rects", "region_corners"]


@runtime_checkable
class GraspPredictor(Protocol):
    """Anything that predicts grasp rectangles on one RGB image, in that image's pixels.

    ``predict(rgb)`` takes an ``(H, W, 3)`` uint8 image and returns a
    :class:`~fvitgrasp.geometry.rects.GraspRects` or corners ``(N, 4, 2)`` / ``(4, 2)``
    (Cornell order), best first. A predictor with a zoom stage also says ``zooms = True``
    and takes ``predict(rgb, centre=(x, y))``: the object is there, predict the grasp on it
    (:attr:`HybridSettings.zoom_on_object`).
    """

    def predict(self, rgb: np.ndarray) -> GraspRects | np.ndarray: ...


@dataclass
class HybridSettings:
    """``margin_px``: the predicted rectangle grows by this many pixels on every side (a
    rectangle is a jaw footprint, thinner than the object it grasps); ``min_w_px`` /
    ``min_h_px``: the region is at least this large before the margin; ``min_points``: fewer
    cloud points in the region than this -> fall back to the whole cloud; ``n_rects``: how
    many of the predictor's rectangles (best first) make the region (their union);
    ``column``: the region reaches down to the floor -- the world column under the grown
    rectangle (lifted at the object's top), between the bin's crop's floor and top, projected back
    into the image -- so that the object's sides below a detected top face are searched
    too (without them a standing box's grasp sees only its top edges: pads that slip, and
    the box's height unknown to the planner); False: the grown rectangle's pixels only.
    ``context_voxel``: the look's sparse points of the whole object, thinned to this voxel
    (m), are what the region's candidates must keep the open gripper off beyond the region
    (``search_grasps(context_W=...)``); a finger (12 x 20 mm) cannot pass between points 8 mm
    apart, and the test costs a tenth of the unthinned one's. ``zoom_on_object``: a
    predictor with a zoom stage (``predictor.zooms``) crops about the object's visible
    centre in the image (the look's sparse points, projected) instead of running its first
    stage to find it: depth has already said where the object is, so the detector's time
    goes to where and how to grasp it (about half the inference). ``plan_tries``: how many
    of the region's candidates the planner tries before it widens to the whole bin (they lie
    close together, and when the first fail to plan, no arm pose beside a wall, the rest
    failed alike: 8 such plans took 1.1 s, drop seed 5107); the region's checks stop once
    that many passed."""

    margin_px: float = 12.0
    min_w_px: float = 20.0
    min_h_px: float = 20.0
    min_points: int = 15
    n_rects: int = 1
    column: bool = True
    context_voxel: float = 0.008
    zoom_on_object: bool = True
    plan_tries: int = 3

    def __post_init__(self) -> None:
        if int(self.plan_tries) < 1:
            raise ValueError(f"HybridSettings.plan_tries must be >= 1, found {self.plan_tries!r}")


def as_rects(pred) -> GraspRects:
    if isinstance(pred, GraspRects):
        return pred
    arr = np.asarray(pred, dtype=float)
    if arr.shape == (4, 2) or (arr.ndim == 3 and arr.shape[1:] == (4, 2)):
        return GraspRects.from_corners(arr)
    raise ValueError(f"a predictor must return GraspRects or corners (N, 4, 2), found {type(pred).__name__} "
                     f"of shape {np.shape(pred)}")


def region_corners(rects: GraspRects, settings: HybridSettings, min_w_px: float | None = None) -> np.ndarray:
    """Corners (N, 4, 2) of the predicted rectangles grown to the seed region. ``min_w_px``
    (default ``settings.min_w_px``) is the least width along the closing edge before the
    margin: the proposer passes the open gripper's outer width in pixels, so that all that
    could lie between or under the open fingers is in the region and its checks."""
    a = rects.array.copy()
    min_w = settings.min_w_px if min_w_px is None else max(settings.min_w_px, float(min_w_px))
    a[:, 3] = np.maximum(a[:, 3], min_w) + 2 * settings.margin_px
    a[:, 4] = np.maximum(a[:, 4], settings.min_h_px) + 2 * settings.margin_px
    return GraspRects(a).corners()
