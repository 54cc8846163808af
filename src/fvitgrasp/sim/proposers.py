"""Grasp proposers: the one place where the geometric and the hybrid method differ.

A proposer takes the rendered RGB-D view of a bin (:class:`~fvitgrasp.sim.perception.BinView`)
and returns grasp candidates checked against the bins (:class:`Proposal`). The episode's
state machine (look, propose, plan, execute, verify) calls it and never asks which method
it is.

- :class:`GeometricProposer`: the whole bin's cloud (every depth pixel inside the bin),
  normals, antipodal search on it.
- :class:`HybridProposer`: the detector runs on the RGB image *first*; only the depth
  pixels inside its predicted rectangle (grown by a margin) are lifted into the world, with
  heights bounded by the bin's floor and rim (the paper's Z bound; up to 5 cm above the rim,
  ``CloudSettings.above_rim``), downsampled and given normals; the antipodal search and its
  checks run on that small cloud. The bins' walls and floor the checks need come from the
  scenario's geometry, not from discarded points. When the region holds too few points, or
  no feasible grasp, the whole bin is searched as the geometric method does, and the
  proposal says so (``fallback``); when the region's candidates all fail to plan, the
  episode asks the proposal to ``widen`` to the whole bin.

The predictor is passed in (anything with ``predict(rgb) -> GraspRects``; in practice
:class:`fvitgrasp.inference.GraspDetector`), so ``sim`` never imports torch. Load it *before*
the first VTK render in a process (see :mod:`fvitgrasp.sim.hybrid`).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from fvitgrasp.sim.hybrid import HybridSettings, as_rects, region_corners
from fvitgrasp.sim.perception import BinView, CloudSettings, polygon_pixels, region_columns, view_cloud

__all__ = ["Proposal", "GraspProposer", "GeometricProposer", "HybridProposer", "straight_down"]


@dataclass
class Proposal:
    """What a proposer found on one view, and what it cost.

    ``found`` is the search result (candidates best first, which are feasible); ``p_W`` /
    ``n_W`` the cloud it searched; times in seconds of wall clock: ``t_cloud_s`` (lifting,
    downsampling, normals), ``t_detector_s`` (the predictor's inference, 0 for geometry),
    ``t_search_s`` (antipodal sampling, scoring and the Drake-side checks).
    """

    found: object
    p_W: np.ndarray
    n_W: np.ndarray
    t_cloud_s: float = 0.0
    t_detector_s: float = 0.0
    t_search_s: float = 0.0
    n_points_processed: int = 0   # depth pixels lifted into the world
    fallback: str = ""            # why the whole bin was searched after all (empty: it was not)
    info: dict = field(default_factory=dict)
    # A wider search to fall back on when none of these candidates plans (the hybrid's
    # region -> the whole bin): ``widen(view, scenario, rng, checker, reason=...) ->
    # Proposal`` (``reason`` is recorded as its fallback), also used for re-picks; None
    # when there is nothing wider.
    widen: Callable | None = field(default=None, repr=False)
    # How many of the candidates the planner tries before it gives up on this proposal (or
    # widens it); None: the episode's ``max_plan_attempts``. The search checked no more
    # than that many: checks beyond what the planner will try are wasted.
    plan_tries: int | None = None

    @property
    def t_method_s(self) -> float:
        """The part the method changes: cloud building plus grasp search, inference included."""
        return self.t_cloud_s + self.t_detector_s + self.t_search_s


def gripper_width_px(view: BinView, rect, gripper=None) -> float:
    """The open gripper's outer width (finger to finger, m) in pixels at the depth seen at
    ``rect``'s centre (0 without a valid depth there): the region must hold everything that
    could lie between or under the open fingers, or the search's checks cannot see it."""
    from fvitgrasp.geometry.gripper import WSG_50

    gripper = gripper or WSG_50
    boxes = gripper.finger_boxes()
    outer = float(boxes[:, :, 0].max() - boxes[:, :, 0].min())
    H, W = view.depth.shape[:2]
    u = int(np.clip(round(float(rect[0])), 0, W - 1))
    v = int(np.clip(round(float(rect[1])), 0, H - 1))
    patch = np.asarray(view.depth)[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4]
    z = patch[np.isfinite(patch) & (patch > 0)]
    return float(view.intrinsics.fx * outer / np.median(z)) if len(z) else 0.0


def object_centre_px(view: BinView) -> tuple[float, float] | None:
    """Image pixel ``(x, y)`` at the middle of the object as the camera sees it: the mean
    projection of the look's sparse object points (the visible silhouette's centroid); None
    without points (the detector then finds the object itself)."""
    from fvitgrasp.geometry.camera import invert_pose, project, transform_points

    pts = view.object_points_W
    if pts is None or len(pts) == 0:
        return None
    uv = project(transform_points(invert_pose(view.X_WC), pts), view.intrinsics)
    uv = uv[np.isfinite(uv).all(axis=1)]
    return (float(uv[:, 0].mean()), float(uv[:, 1].mean())) if len(uv) else None


def _centre(points_W: np.ndarray | None) -> np.ndarray | None:
    from fvitgrasp.sim.grasping import footprint_centre

    return footprint_centre(points_W) if points_W is not None and len(points_W) else None


def rect_closing_axis_W(rect, view: BinView, u: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """The world horizontal direction of a predicted rectangle's closing edge ``(cx, cy,
    theta, w, h)``: its two jaw ends lifted at the median depth of the region's pixels
    ``(u, v)``; None without a rectangle or valid depth."""
    from fvitgrasp.geometry.camera import backproject, transform_points

    if rect is None or len(u) == 0:
        return None
    z = np.asarray(view.depth)[np.asarray(v, int), np.asarray(u, int)]
    z = z[np.isfinite(z) & (z > 0)]
    if len(z) == 0:
        return None
    cx, cy, theta, w = (float(a) for a in rect[:4])
    d = 0.5 * max(w, 10.0) * np.array([np.cos(theta), np.sin(theta)])
    ends = backproject(np.array([cx - d[0], cx + d[0]]), np.array([cy - d[1], cy + d[1]]),
                       np.full(2, float(np.median(z))), view.intrinsics)
    a = np.diff(transform_points(view.X_WC, ends), axis=0)[0]
    a[2] = 0.0
    n = np.linalg.norm(a)
    return a / n if n > 1e-9 else None


class GraspProposer(Protocol):
    """``propose(view, scenario, rng, checker) -> Proposal``; ``name`` labels the records."""

    name: str

    def propose(self, view: BinView, scenario, rng: np.random.Generator, checker) -> Proposal: ...


def _whole_bin(view: BinView, scenario, rng, checker, cloud: CloudSettings, search) -> Proposal:
    from fvitgrasp.sim.grasping import narrow_axis, search_grasps

    t0 = time.perf_counter()
    p_W, n_W, n_raw = view_cloud(view, cloud)
    t1 = time.perf_counter()
    found = search_grasps(p_W, n_W, scenario, view.bin_name, rng, checker, settings=search,
                          closing_axis_W=narrow_axis(p_W))
    t2 = time.perf_counter()
    n_pixels = int(np.isfinite(view.depth).sum())
    return Proposal(found, p_W, n_W, t1 - t0, 0.0, t2 - t1, n_pixels)


def straight_down(view: BinView, scenario, rng: np.random.Generator, checker,
                  cloud: CloudSettings | None = None) -> Proposal:
    """The whole bin searched again for the approaches the arm reaches most easily: each
    seed's roll 0 only (straight down where the closing axis is horizontal), from the most
    seeds the settings allow. Either method's episode asks for it when none of its candidates
    plans. The search ranks approaches tilted up to 60 degrees nearly as high as straight
    ones, and over the far side of the bin every tilted one can be out of reach: a standing
    mustard bottle 6 cm past the bin's centre had all its 8 best candidates tilted by 30 or
    60 degrees and none with an inverse-kinematics solution, while the straight-down ones
    that a search with every seed finds have one."""
    import dataclasses

    from fvitgrasp.sim.grasping import GraspSearchSettings

    search = dataclasses.replace(GraspSearchSettings(), n_rotations=1, seeds_per_point=None)
    proposal = _whole_bin(view, scenario, rng, checker, cloud or CloudSettings(), search)
    proposal.info = {"search": "straight down"}
    return proposal


@dataclass
class GeometricProposer:
    """Antipodal search on the whole bin's cloud."""

    cloud: CloudSettings = field(default_factory=CloudSettings)
    search: object | None = None  # GraspSearchSettings; None = defaults
    name: str = "geometric"

    def propose(self, view: BinView, scenario, rng: np.random.Generator, checker) -> Proposal:
        return _whole_bin(view, scenario, rng, checker, self.cloud, self.search)


@dataclass
class HybridProposer:
    """Detector region first, then the antipodal search on that region's cloud only.

    ``search`` are the search settings inside the region (default: the geometric search's),
    with the checks stopping once ``settings.plan_tries`` candidates passed: the planner
    tries no more of them before it widens to the whole bin (see :meth:`region_search`);
    the whole-bin fallback uses the defaults.
    """

    predictor: object
    settings: HybridSettings = field(default_factory=HybridSettings)
    cloud: CloudSettings = field(default_factory=CloudSettings)
    search: object | None = None
    name: str = "hybrid"

    def __post_init__(self) -> None:
        if not callable(getattr(self.predictor, "predict", None)):
            raise TypeError(f"predictor {type(self.predictor).__name__} has no predict(rgb) method")

    @staticmethod
    def closing_axis(view: BinView, rect, u: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """The detector says where, geometry how: across the narrow side of the whole
        object's footprint (from the look's sparse points) when it is elongated, as the
        geometric method does; else (a round footprint, or no points) the detected
        rectangle's closing edge. Closing a few degrees off a box's faces, as a regressed
        angle is, leaves one pad sphere touching per finger: a pivot the box swings about."""
        from fvitgrasp.sim.grasping import narrow_axis

        pts = view.object_points_W
        axis = narrow_axis(pts) if pts is not None and len(pts) >= 3 else None
        return axis if axis is not None else rect_closing_axis_W(rect, view, u, v)

    def region_search(self):
        """The region's search settings: ``search`` (default: the geometric search's) with
        the same stopping rule read for this proposal, checks best first until as many
        passed as the planner will try (``settings.plan_tries``, where the whole bin's
        search checks until its planner's 8)."""
        import dataclasses

        from fvitgrasp.sim.grasping import GraspSearchSettings

        base = self.search or GraspSearchSettings()
        tries = int(self.settings.plan_tries)
        wanted = tries if base.max_feasible is None else min(int(base.max_feasible), tries)
        return dataclasses.replace(base, max_feasible=wanted, planner_tries=min(base.planner_tries, tries))

    def context(self, view: BinView) -> np.ndarray | None:
        """The look's sparse points of the whole object, thinned to ``settings.context_voxel``:
        what the open gripper must not touch beyond the searched region."""
        from fvitgrasp.geometry.pointcloud import voxel_downsample

        pts = view.object_points_W
        if pts is None or len(pts) == 0:
            return None
        return voxel_downsample(pts, self.settings.context_voxel)

    def region(self, view: BinView) -> tuple[np.ndarray, float, dict]:
        """The predicted rectangles grown to the region: corners (N, 4, 2), the detector's
        time (s, the zoom centre's projection included) and what to record."""
        t0 = time.perf_counter()
        centre = None
        if self.settings.zoom_on_object and getattr(self.predictor, "zooms", False):
            centre = object_centre_px(view)
        pred = self.predictor.predict(view.rgb) if centre is None else self.predictor.predict(view.rgb, centre=centre)
        rects = as_rects(pred)[: self.settings.n_rects]
        t_detector = time.perf_counter() - t0
        corners = (region_corners(rects, self.settings, gripper_width_px(view, rects.array[0]))
                   if len(rects) else np.zeros((0, 4, 2)))
        info = {"rect": [round(float(x), 2) for x in rects.array[0]] if len(rects) else None,
                "region_corners": np.round(corners, 1).tolist(),
                "zoom_centre": None if centre is None else [round(float(c), 1) for c in centre]}
        return corners, t_detector, info

    def propose(self, view: BinView, scenario, rng: np.random.Generator, checker) -> Proposal:
        import copy

        from fvitgrasp.sim.grasping import search_grasps

        # Common random numbers: should the whole bin be searched on this view (a fallback now,
        # or a widening when no region candidate plans), it draws what the geometric method's
        # search of the same view draws, so that a paired comparison differs only where the
        # methods do (the region's search would otherwise have moved the generator on).
        whole_rng = copy.deepcopy(rng)
        corners, t_detector, info = self.region(view)
        t0 = time.perf_counter()
        H, W = view.depth.shape[:2]
        polygons, footprints = region_columns(view, corners) if self.settings.column else (corners, None)
        info["region_polygons"] = [np.round(p, 1).tolist() for p in polygons]
        u, v = polygon_pixels(polygons, W, H)
        p_W, n_W, n_raw = view_cloud(view, self.cloud, pixels=(u, v), footprints_xy=footprints)
        t1 = time.perf_counter()
        info["n_region_points"] = int(len(p_W))
        proposal = None
        reason = ""
        if len(corners) == 0:
            reason = "the detector returned no rectangle"
        elif len(p_W) < self.settings.min_points:
            reason = f"the detected region holds {len(p_W)} cloud points (< {self.settings.min_points})"
        else:
            found = search_grasps(p_W, n_W, scenario, view.bin_name, rng, checker, settings=self.region_search(),
                                  closing_axis_W=self.closing_axis(view, info["rect"], u, v),
                                  object_centre_W=_centre(view.object_points_W),
                                  context_W=self.context(view))
            t2 = time.perf_counter()
            proposal = Proposal(found, p_W, n_W, t1 - t0, t_detector, t2 - t1, int(len(u)), info=info,
                                widen=functools.partial(self._widen, info=info, same_view=(view, whole_rng)),
                                plan_tries=int(self.settings.plan_tries))
            if not found.feasible.any():
                reason = "no feasible grasp in the detected region"
        if not reason:
            return proposal
        whole = _whole_bin(view, scenario, whole_rng, checker, self.cloud, None)
        spent = proposal if proposal is not None else Proposal(None, p_W, n_W, t1 - t0, t_detector)
        whole.t_cloud_s += spent.t_cloud_s
        whole.t_search_s += spent.t_search_s
        whole.t_detector_s = spent.t_detector_s
        whole.n_points_processed += int(len(u))
        whole.fallback = reason
        whole.info = info
        return whole

    def _widen(self, view: BinView, scenario, rng: np.random.Generator, checker, info: dict,
               reason: str = "no candidate in the detected region plans", same_view=None) -> Proposal:
        """The whole bin, searched after the region's candidates all failed to plan (or for
        a re-pick, see :func:`fvitgrasp.sim.episode.run_episode`). On the region's own view
        (``same_view``: that view and the generator as it was before the region's search)
        it draws as the geometric method's search of that view does."""
        if same_view is not None and same_view[0] is view:
            rng = same_view[1]
        whole = _whole_bin(view, scenario, rng, checker, self.cloud, None)
        whole.fallback = reason
        whole.info = dict(info)
        return whole
