"""The hybrid method: a learned detector says *where* to grasp, geometry says *how*.

A :class:`GraspPredictor` (any object with ``predict(rgb) -> GraspRects`` or corners; in
practice :class:`fvitgrasp.inference.GraspDetector`, which the CLI builds and passes in, so
``sim`` never imports torch) looks at the source camera's RGB image. Its best rectangle,
enlarged by a margin, is lifted into the world: the cloud points whose image falls inside
the region (:func:`fvitgrasp.geometry.camera.points_in_image_polygon`) and that lie in the
region's world box between the bin's floor and rim
(:func:`fvitgrasp.geometry.camera.region_world_box`) become the *seed mask* of the antipodal
search (``run_episode(..., seed_mask_fn=...)``). The whole cloud still serves for collisions
and scoring; only the seeds are narrowed. When the region holds fewer than ``min_points``
cloud points (a prediction beside the object) the search falls back to the whole cloud, and
the log says so.

The detector's inference runs inside the episode's grasp-search timer (the seed mask is
computed there), so ``t_grasp_search_s`` of the hybrid includes it and is comparable with the
geometric method's; :attr:`HybridSeedMask.log` also records it separately.

Process order matters: load the detector (import torch / torchvision) *before* the first
VTK render in the process. Importing torchvision after Drake's VTK renderer has drawn (with
Mesa's llvmpipe) crashed the interpreter here (segmentation fault while triton loads; both
bring an LLVM). ``fvitgrasp simulate --method hybrid`` loads the detector first.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from fvitgrasp.geometry.camera import points_in_image_polygon, region_world_box
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.sim.scenario import Scenario

__all__ = ["GraspPredictor", "HybridSettings", "HybridSeedMask", "region_corners"]


@runtime_checkable
class GraspPredictor(Protocol):
    """Anything that predicts grasp rectangles on one RGB image, in that image's pixels.

    ``predict(rgb)`` takes an ``(H, W, 3)`` uint8 image and returns a
    :class:`~fvitgrasp.geometry.rects.GraspRects` or corners ``(N, 4, 2)`` / ``(4, 2)``
    (Cornell order), best first.
    """

    def predict(self, rgb: np.ndarray) -> GraspRects | np.ndarray: ...


@dataclass
class HybridSettings:
    """``margin_px``: the predicted rectangle grows by this many pixels on every side (a
    rectangle is a jaw footprint, thinner than the object it grasps); ``min_w_px`` /
    ``min_h_px``: the region is at least this large before the margin; ``min_points``: fewer
    cloud points in the region than this -> fall back to the whole cloud; ``n_rects``: how
    many of the predictor's rectangles (best first) make the region (their union)."""

    margin_px: float = 12.0
    min_w_px: float = 20.0
    min_h_px: float = 20.0
    min_points: int = 15
    n_rects: int = 1


def _as_rects(pred) -> GraspRects:
    if isinstance(pred, GraspRects):
        return pred
    arr = np.asarray(pred, dtype=float)
    if arr.shape == (4, 2) or (arr.ndim == 3 and arr.shape[1:] == (4, 2)):
        return GraspRects.from_corners(arr)
    raise ValueError(f"a predictor must return GraspRects or corners (N, 4, 2), found {type(pred).__name__} "
                     f"of shape {np.shape(pred)}")


def region_corners(rects: GraspRects, settings: HybridSettings) -> np.ndarray:
    """Corners (N, 4, 2) of the predicted rectangles grown to the seed region."""
    a = rects.array.copy()
    a[:, 3] = np.maximum(a[:, 3], settings.min_w_px) + 2 * settings.margin_px
    a[:, 4] = np.maximum(a[:, 4], settings.min_h_px) + 2 * settings.margin_px
    return GraspRects(a).corners()


@dataclass
class HybridSeedMask:
    """``seed_mask_fn`` for :func:`fvitgrasp.sim.episode.run_episode`: the predictor's region
    of the observed bin as a mask over the observation's cloud (``None`` = whole cloud).

    Every call appends to :attr:`log`: ``t_predict_s``, ``t_region_s``, ``n_region_points``,
    ``fallback`` (bool) with a ``reason``, the predicted rectangle and the world box.
    """

    predictor: GraspPredictor
    scenario: Scenario
    settings: HybridSettings = field(default_factory=HybridSettings)
    log: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if not callable(getattr(self.predictor, "predict", None)):
            raise TypeError(f"predictor {type(self.predictor).__name__} has no predict(rgb) method")

    def __call__(self, obs) -> np.ndarray | None:
        entry: dict = {"bin": obs.bin_name}
        t0 = time.perf_counter()
        rects = _as_rects(self.predictor.predict(obs.rgb))
        entry["t_predict_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        mask = self.mask(obs, rects, entry)
        entry["t_region_s"] = time.perf_counter() - t0
        self.log.append(entry)
        return mask

    def mask(self, obs, rects: GraspRects, entry: dict | None = None) -> np.ndarray | None:
        """The seed mask for ``rects`` on ``obs`` (``None`` and ``entry['fallback']`` when
        the region holds too few cloud points)."""
        entry = {} if entry is None else entry
        s = self.settings
        p_W = np.asarray(obs.p_W)
        rects = rects[: s.n_rects]
        entry["rect"] = [round(float(x), 2) for x in rects.array[0]] if len(rects) else None
        if len(rects) == 0:
            entry.update(fallback=True, reason="the predictor returned no rectangle", n_region_points=0)
            return None
        spec = self.scenario.bin(obs.bin_name)
        z_floor, z_rim = spec.floor_height, spec.floor_height + spec.inner_size[2]
        # bin spec heights are in the bin frame; the bins stand on the ground (z_W of frame B)
        z0 = float(spec.X_WB()[2, 3])
        inside = np.zeros(len(p_W), dtype=bool)
        boxes = []
        for corners in region_corners(rects, s):
            if not np.isfinite(corners).all():
                continue
            in_poly = points_in_image_polygon(p_W, corners, obs.intrinsics, obs.X_WC)
            try:
                lo, hi = region_world_box(corners, obs.intrinsics, obs.X_WC, z0 + z_floor, z0 + z_rim)
            except ValueError as exc:  # a corner ray that never reaches the bin (above the horizon)
                entry.setdefault("box_errors", []).append(str(exc))
                continue
            in_box = np.all((p_W >= lo) & (p_W <= hi), axis=1)
            inside |= in_poly & in_box
            boxes.append([lo.round(4).tolist(), hi.round(4).tolist()])
        entry["world_boxes"] = boxes
        n = int(inside.sum())
        entry["n_region_points"] = n
        if n < s.min_points:
            entry.update(fallback=True,
                         reason=f"predicted region holds {n} cloud points (< {s.min_points}): whole cloud used")
            return None
        entry["fallback"] = False
        return inside


def summarize_log(log: list[dict]) -> dict:
    """A small record for ``episodes.json``: the calls, how many fell back, and the times."""
    return {
        "n_predictions": len(log),
        "n_fallbacks": int(sum(bool(e.get("fallback")) for e in log)),
        "t_predict_s": float(sum(e.get("t_predict_s", 0.0) for e in log)),
        "t_region_s": float(sum(e.get("t_region_s", 0.0) for e in log)),
        "calls": [{k: v for k, v in e.items() if k != "world_boxes"} for e in log],
    }
