"""The hybrid method: a hand-made predictor (no torch) whose rectangle sits on the object's
projected centre makes the proposer lift only that region's depth pixels (between the bin's
floor and rim) and search there; an empty or off-object region falls back to the whole bin;
one hybrid episode moves the object to the other bin."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.camera import CameraIntrinsics, invert_pose, project, transform_points
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.sim.hybrid import GraspPredictor, HybridSettings, region_corners
from fvitgrasp.sim.perception import BinView, CloudSettings, polygon_pixels, region_columns, view_cloud
from fvitgrasp.sim.proposers import GeometricProposer, HybridProposer
from fvitgrasp.sim.scenario import Scenario

OBJECT, SEED = "006_mustard_bottle", 3  # the geometric method's verified episode


class FixedPredictor:
    """Returns one known rectangle (or its corners) whatever the image, and counts calls."""

    def __init__(self, rect, as_corners: bool = False):
        self.rects = GraspRects(np.asarray(rect, dtype=float).reshape(-1, 5))
        self.as_corners = as_corners
        self.calls = 0

    def predict(self, rgb: np.ndarray):
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
        self.calls += 1
        return self.rects.corners() if self.as_corners else self.rects


class ZoomPredictor(FixedPredictor):
    """A predictor with a zoom stage: records the centre each call was given."""

    zooms = True

    def __init__(self, rect):
        super().__init__(rect)
        self.centres = []

    def predict(self, rgb: np.ndarray, centre=None):
        self.centres.append(centre)
        return super().predict(rgb)


def centre_pixel(view, p_W) -> np.ndarray:
    """Pixel of the cloud's centroid in the view's camera."""
    p_C = transform_points(invert_pose(view.X_WC), p_W.mean(axis=0, keepdims=True))
    return project(p_C, view.intrinsics)[0]


def _top_down_view(depth_floor=1.0, box=(slice(200, 280), slice(280, 360)), box_top=0.9) -> BinView:
    """A camera 1 m above a floor (z_W = 0) looking straight down; a 10 cm high box on it;
    the 'bin interior' is x, y in [-0.3, 0.3], z in [0.004, 0.2]."""
    K = CameraIntrinsics.from_fov_y(640, 480, np.deg2rad(45))
    depth = np.full((480, 640), depth_floor, dtype=np.float32)
    depth[box] = box_top
    depth[:, :20] = 0.7    # a "wall" strip, outside the interior box
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.diag([1.0, -1.0, -1.0])
    X_WC[:3, 3] = [0, 0, 1.0]
    rgb = np.zeros((480, 640, 3), dtype=np.uint8)
    return BinView("bin1", "camera1", rgb, depth, K, X_WC, np.array([-0.3, -0.3, 0.004]),
                   np.array([0.3, 0.3, 0.2]))


def test_region_lifts_only_its_pixels_and_excludes_floor_and_walls():
    view = _top_down_view()
    # a square half on the box (rows 200-279, columns 280-359), half on the floor
    square = np.array([[300, 240], [400, 240], [400, 300], [300, 300]], dtype=float)
    u, v = polygon_pixels([square], 640, 480)
    assert len(u) == 101 * 61  # pixel centres on the boundary count as inside
    assert u.min() == 300 and u.max() == 400 and v.min() == 240 and v.max() == 300
    p_W, n_W, n_raw = view_cloud(view, CloudSettings(voxel_size=1e-4), pixels=(u, v))
    on_box = np.sum((u < 360) & (v < 280))
    assert n_raw == on_box            # the floor pixels in the region fall below the crop
    np.testing.assert_allclose(p_W[:, 2], 0.1, atol=1e-6)
    uv = project(transform_points(invert_pose(view.X_WC), p_W), view.intrinsics)
    assert np.all((uv >= square.min(axis=0) - 0.5) & (uv <= square.max(axis=0) + 0.5))
    # a region over the wall strip lifts nothing: the wall is outside the bin's interior
    wall = np.array([[0, 100], [15, 100], [15, 200], [0, 200]], dtype=float)
    assert view_cloud(view, pixels=polygon_pixels([wall], 640, 480))[2] == 0
    # the whole view: the box only (floor and wall cropped away)
    assert view_cloud(view, CloudSettings(voxel_size=1e-4))[2] == 80 * 80


@pytest.mark.parametrize("tilt_deg", [0.0, 25.0])
def test_object_points_are_every_other_pixel_lifted_and_cropped(tilt_deg):
    """The look's sparse points come from cached world rays, height first; they must be the
    plain back-projection of every second pixel (bad depths skipped), cropped to the bin, for
    each camera pose (the cache is keyed by it: the second pose must not get the first's rays)."""
    import dataclasses

    from fvitgrasp.geometry.camera import backproject
    from fvitgrasp.geometry.pointcloud import crop_box
    from fvitgrasp.sim.perception import object_points

    view = _top_down_view()
    depth = view.depth.copy()
    depth[100:110, 100:110] = np.inf   # too far
    depth[120:125, 100:110] = 0.0      # no return
    depth[130:135, 100:110] = np.nan
    c, s = np.cos(np.deg2rad(tilt_deg)), np.sin(np.deg2rad(tilt_deg))
    X_WC = view.X_WC.copy()
    X_WC[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ X_WC[:3, :3]
    view = dataclasses.replace(view, depth=depth, X_WC=X_WC)
    v, u = np.mgrid[0:480:2, 0:640:2]
    z = depth[v, u].ravel().astype(float)
    ok = np.isfinite(z) & (z > 0)
    p_W = transform_points(X_WC, backproject(u.ravel()[ok], v.ravel()[ok], z[ok], view.intrinsics))
    expected = p_W[crop_box(p_W, view.crop_lo_W, view.crop_hi_W)]
    got = object_points(view)
    assert len(expected) > 100
    np.testing.assert_allclose(got, expected, atol=1e-9)
    with pytest.raises(ValueError, match=r"camera 'camera1' has shape \(240, 320\) but its intrinsics are 640x480"):
        object_points(dataclasses.replace(view, depth=depth[::2, ::2]))


def _standing_box_view() -> tuple[BinView, float]:
    """The top-down camera of :func:`_top_down_view` over a 10 cm high box whose footprint is
    x in [0.1, 0.2], y in [-0.05, 0.05]: its top face, and its side face x = 0.1, which faces
    the camera's axis and so is seen beside the top face. Returns the view and the top
    face's first column."""
    view = _top_down_view(box=(slice(0, 0), slice(0, 0)))
    K, depth = view.intrinsics, view.depth
    u = np.arange(640)[None, :].repeat(480, 0).astype(float)
    v = np.arange(480)[:, None].repeat(640, 1).astype(float)
    x_top = (u - K.cx) * 0.9 / K.fx
    y_top = -(v - K.cy) * 0.9 / K.fy
    top = (x_top >= 0.1) & (x_top <= 0.2) & (np.abs(y_top) <= 0.05)
    with np.errstate(divide="ignore"):
        z_side = np.where(u > K.cx, K.fx * 0.1 / (u - K.cx), np.inf)  # camera depth on the plane x_W = 0.1
    y_side = -(v - K.cy) * z_side / K.fy
    side = (z_side > 0.9) & (z_side <= 1.0) & (np.abs(y_side) <= 0.05)
    depth[top] = 0.9
    depth[side] = z_side[side]
    return view, float(K.cx + K.fx * 0.1 / 0.9)


def test_the_column_region_reaches_the_side_below_a_detected_top():
    view, u_edge = _standing_box_view()
    # a region on the top face, a few pixels over its edge nearest the camera's axis
    corners = np.array([[u_edge - 3, 220], [u_edge + 30, 220], [u_edge + 30, 260], [u_edge - 3, 260]], dtype=float)
    fine = CloudSettings(voxel_size=1e-3)
    rect_only, _, _ = view_cloud(view, fine, pixels=polygon_pixels([corners], 640, 480))
    assert rect_only[:, 2].min() > 0.05  # the top face and the side's top few centimetres
    polygons, footprints = region_columns(view, [corners])
    p_W, _, _ = view_cloud(view, fine, pixels=polygon_pixels(polygons, 640, 480), footprints_xy=footprints)
    side = p_W[p_W[:, 2] < 0.09]
    assert len(side) > 20 and np.allclose(side[:, 0], 0.1, atol=2e-3)   # the side face ...
    assert side[:, 2].min() < 0.01                                      # ... down to the floor
    top = p_W[p_W[:, 2] >= 0.09]
    assert len(top) >= 0.9 * len(rect_only)
    # nothing from outside the footprint: the column is under the region, not the whole box
    lo, hi = footprints[0].min(axis=0), footprints[0].max(axis=0)
    assert np.all((p_W[:, :2] >= lo - 1e-3) & (p_W[:, :2] <= hi + 1e-3))
    assert top[:, 0].max() < 0.2 - 0.02


def test_the_column_stops_just_above_the_objects_top():
    """With the look's object points in the view, the column under a region reaches 1 cm
    above their highest point instead of the crop's top: a smaller image, fewer pixels to
    lift, and the same cloud (nothing but air lies above the object)."""
    from fvitgrasp.sim.perception import object_points

    view, u_edge = _standing_box_view()
    corners = np.array([[u_edge - 3, 220], [u_edge + 30, 220], [u_edge + 30, 260], [u_edge - 3, 260]], dtype=float)
    fine = CloudSettings(voxel_size=1e-3)
    tall, tall_fp = region_columns(view, [corners])
    view.object_points_W = object_points(view)
    top = float(view.object_points_W[:, 2].max())
    assert top < view.crop_hi_W[2] - 0.05
    low, low_fp = region_columns(view, [corners])
    u_tall, _ = polygon_pixels(tall, 640, 480)
    u_low, _ = polygon_pixels(low, 640, 480)
    assert len(u_low) < len(u_tall)
    np.testing.assert_allclose(low_fp[0], tall_fp[0])
    p_tall, _, _ = view_cloud(view, fine, pixels=polygon_pixels(tall, 640, 480), footprints_xy=tall_fp)
    p_low, _, _ = view_cloud(view, fine, pixels=polygon_pixels(low, 640, 480), footprints_xy=low_fp)
    assert len(p_low) == len(p_tall) and np.allclose(np.sort(p_low[:, 2]), np.sort(p_tall[:, 2]))


def test_region_pixels_are_clipped_to_the_image():
    corners = np.array([[-50, -50], [30, -50], [30, 10], [-50, 10]], dtype=float)
    u, v = polygon_pixels([corners], 640, 480)
    assert len(u) == 31 * 11 and u.min() == 0 and v.min() == 0
    assert len(polygon_pixels([corners + 2000], 640, 480)[0]) == 0
    assert len(polygon_pixels([np.full((4, 2), np.nan)], 640, 480)[0]) == 0


@pytest.fixture(scope="module")
def scenario():
    return Scenario(OBJECT, SEED)


@pytest.fixture(scope="module")
def view(drake_models, scenario):
    from fvitgrasp.sim import perception
    from fvitgrasp.sim.station import build_scene_diagram, settle_object
    from fvitgrasp.sim.synthetic import _Scene

    X_WO = settle_object(scenario)
    diagram, _, _ = build_scene_diagram(scenario, X_WO, include_picture=False)
    return perception.look(_Scene(diagram, scenario), diagram.CreateDefaultContext(), "bin1")


@pytest.fixture(scope="module")
def whole_cloud(view):
    p_W, _, _ = view_cloud(view)
    assert len(p_W) > 200
    return p_W


@pytest.fixture(scope="module")
def checker(drake_models, scenario):
    from fvitgrasp.sim.grasping import GripperCollisionChecker

    return GripperCollisionChecker(scenario)


def test_fake_predictor_satisfies_the_protocol():
    assert isinstance(FixedPredictor([0, 0, 0, 10, 5]), GraspPredictor)
    with pytest.raises(TypeError, match="no predict"):
        HybridProposer(object())


def test_the_zoom_stage_crops_about_the_objects_visible_centre():
    from fvitgrasp.sim.proposers import object_centre_px

    view = _top_down_view()
    assert object_centre_px(view) is None  # no look points: the detector finds the object itself
    # the box's top (rows 200-279, columns 280-359) lifted into the world: its projections'
    # mean is the middle of those pixels
    vv, uu = np.mgrid[200:280, 280:360]
    from fvitgrasp.geometry.camera import backproject

    view.object_points_W = transform_points(view.X_WC, backproject(uu.ravel(), vv.ravel(), 0.9, view.intrinsics))
    np.testing.assert_allclose(object_centre_px(view), (319.5, 239.5), atol=1e-6)
    zoom = ZoomPredictor([319.5, 239.5, 0.0, 40, 20])
    _, _, info = HybridProposer(zoom).region(view)
    assert zoom.centres == [pytest.approx((319.5, 239.5))] and info["zoom_centre"] == [319.5, 239.5]
    HybridProposer(zoom, HybridSettings(zoom_on_object=False)).region(view)
    assert zoom.centres[-1] is None  # the detector's own first stage
    plain = FixedPredictor([319.5, 239.5, 0.0, 40, 20])  # no zoom stage: predict(rgb) only
    _, _, info = HybridProposer(plain).region(view)
    assert plain.calls == 1 and info["zoom_centre"] is None


def test_region_grows_by_the_margin():
    rects = GraspRects([[100, 50, 0.3, 30, 8]])
    corners = region_corners(rects, HybridSettings(margin_px=5, min_w_px=0, min_h_px=20))
    grown = GraspRects.from_corners(corners)
    np.testing.assert_allclose(grown.array[0], [100, 50, 0.3, 40, 30], atol=1e-9)


@pytest.mark.sim
@pytest.mark.parametrize("as_corners", [False, True])
def test_hybrid_searches_only_the_predicted_region(view, whole_cloud, scenario, checker, as_corners):
    u, v = centre_pixel(view, whole_cloud)
    # the grown rectangle's pixels only (the column to the floor: test_the_column_region_...)
    settings = HybridSettings(margin_px=0, min_w_px=0, min_h_px=0, min_points=5, column=False)
    predictor = FixedPredictor([u, v, 0.0, 40, 40], as_corners=as_corners)
    proposal = HybridProposer(predictor, settings).propose(view, scenario, np.random.default_rng(0), checker)
    assert predictor.calls == 1 and proposal.fallback == ""
    from fvitgrasp.sim.proposers import gripper_width_px

    assert 5 <= len(proposal.p_W) < 0.8 * len(whole_cloud)  # a part of the object, not all of it
    # the 40 px square, widened along its closing edge (u) to the open gripper's width
    w = max(40.0, gripper_width_px(view, [u, v, 0.0, 40, 40]))
    assert np.floor(w) * 40 <= proposal.n_points_processed <= np.ceil(w + 1) * 41
    uv = project(transform_points(invert_pose(view.X_WC), proposal.p_W), view.intrinsics)
    assert np.all(np.abs(uv[:, 0] - u) <= w / 2 + 1.5) and np.all(np.abs(uv[:, 1] - v) <= 21.5)
    assert proposal.t_method_s >= proposal.t_search_s
    found = proposal.found
    assert found.feasible.any()
    np.testing.assert_array_equal(found.grasps.seed_index < len(proposal.p_W), True)
    wider = proposal.widen(view, scenario, np.random.default_rng(0), checker)  # when none plans
    assert len(wider.p_W) == len(whole_cloud) and "plans" in wider.fallback
    assert wider.info["region_corners"] == proposal.info["region_corners"] and wider.t_detector_s == 0


@pytest.mark.sim
def test_the_region_checks_stop_at_what_the_planner_will_try(view, whole_cloud, scenario, checker, monkeypatch):
    """One stopping rule for both methods, read per proposal: checks best first until as many
    passed as the planner tries. The region's planner tries ``plan_tries`` before it widens,
    so its checks stop there, with the same best candidates as a search checking to 8."""
    from fvitgrasp.sim.grasping import GraspSearchSettings

    u, v = centre_pixel(view, whole_cloud)
    predictor = FixedPredictor([u, v, 0.0, 60, 60])
    calls = []
    clearance = checker.clearance
    monkeypatch.setattr(checker, "clearance", lambda X, **kw: (calls.append(len(X)), clearance(X, **kw))[1])
    found = {}
    for tries in (3, 8):
        calls.clear()
        proposer = HybridProposer(predictor, HybridSettings(min_points=5, plan_tries=tries))
        assert proposer.region_search().max_feasible == tries == proposer.region_search().planner_tries
        proposal = proposer.propose(view, scenario, np.random.default_rng(0), checker)
        assert proposal.fallback == "" and proposal.plan_tries == tries
        found[tries] = (proposal.found, sum(calls))
    (few, n_few), (more, n_more) = found[3], found[8]
    assert 3 <= few.feasible.sum() < more.feasible.sum()
    assert n_few < n_more  # fewer candidates checked by Drake
    assert np.isnan(few.clearance).sum() > np.isnan(more.clearance).sum()
    np.testing.assert_array_equal(few.grasps.X_WG[:3], more.grasps.X_WG[:3])
    # a given search keeps its own settings, less what the planner will not try
    given = HybridProposer(predictor, search=GraspSearchSettings(n_seeds=40)).region_search()
    assert given.n_seeds == 40 and given.max_feasible == 3
    with pytest.raises(ValueError, match="plan_tries"):
        HybridSettings(plan_tries=0)


@pytest.mark.sim
def test_the_region_is_at_least_as_wide_as_the_open_gripper(view, whole_cloud):
    from fvitgrasp.sim.proposers import gripper_width_px

    u, v = centre_pixel(view, whole_cloud)
    z = float(view.depth[int(round(v)), int(round(u))])
    w_px = gripper_width_px(view, [u, v, 0.0, 10, 10])
    assert w_px == pytest.approx(view.intrinsics.fx * 0.145 / z, rel=0.02)  # 14.5 cm finger to finger
    corners = region_corners(GraspRects([[u, v, 0.0, 10, 10]]), HybridSettings(margin_px=0, min_h_px=0), w_px)
    grown = GraspRects.from_corners(corners).array[0]
    assert grown[3] == pytest.approx(w_px) and grown[4] == pytest.approx(10)
    assert gripper_width_px(view, [-50, -50, 0.0, 10, 10]) >= 0  # off the image: clipped, no error


@pytest.mark.sim
def test_hybrid_closes_across_the_objects_narrow_side_and_else_along_the_rectangle(view, whole_cloud):
    import dataclasses

    from fvitgrasp.sim.proposers import rect_closing_axis_W

    u, v = centre_pixel(view, whole_cloud)
    rect = [u, v, 0.4, 40, 20]
    uu, vv = np.meshgrid(np.arange(u - 5, u + 5), np.arange(v - 5, v + 5))
    uu, vv = uu.ravel(), vv.ravel()
    yaw = 0.3  # a box lying along this yaw: 16 x 6 cm footprint
    g = np.stack(np.meshgrid(np.linspace(-0.08, 0.08, 17), np.linspace(-0.03, 0.03, 7)), -1).reshape(-1, 2)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    box = np.column_stack([g @ R.T + [0.6, 0.0], np.full(len(g), 0.05)])
    axis = HybridProposer.closing_axis(dataclasses.replace(view, object_points_W=box), rect, uu, vv)
    np.testing.assert_allclose(np.abs(axis @ [-np.sin(yaw), np.cos(yaw), 0.0]), 1.0, atol=1e-6)  # across
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    can = np.column_stack([0.6 + 0.03 * np.cos(t), 0.03 * np.sin(t), np.full(60, 0.05)])
    for pts in (can, None):  # round, or no points: the detector's angle
        axis = HybridProposer.closing_axis(dataclasses.replace(view, object_points_W=pts), rect, uu, vv)
        np.testing.assert_allclose(axis, rect_closing_axis_W(rect, view, uu, vv))
        assert abs(axis[2]) == 0 and abs(np.linalg.norm(axis) - 1) < 1e-9


@pytest.mark.sim
@pytest.mark.parametrize("rect", ["beside", "none"])
def test_empty_or_off_object_region_falls_back_to_the_whole_bin(view, whole_cloud, scenario, checker, rect):
    u, v = centre_pixel(view, whole_cloud)
    far = [u + 150 if u < 320 else u - 150, v, 0.0, 20, 20]  # on the bin's floor, away from it
    predictor = FixedPredictor(far) if rect == "beside" else FixedPredictor(np.zeros((0, 5)))
    proposal = HybridProposer(predictor, HybridSettings(margin_px=5)).propose(
        view, scenario, np.random.default_rng(0), checker)
    assert proposal.fallback, "the proposal says it searched the whole bin"
    assert ("holds 0 cloud points" in proposal.fallback) if rect == "beside" else ("no rectangle" in proposal.fallback)
    assert len(proposal.p_W) == len(whole_cloud) and proposal.found.feasible.any()
    geometric = GeometricProposer().propose(view, scenario, np.random.default_rng(0), checker)
    assert len(geometric.p_W) == len(whole_cloud) and geometric.fallback == ""
    assert geometric.t_detector_s == 0 and geometric.n_points_processed > len(whole_cloud)


@pytest.mark.sim
def test_the_whole_bin_after_the_region_draws_what_the_geometric_search_draws(view, whole_cloud, scenario, checker):
    """Common random numbers: a region searched and found empty (here every approach is
    refused as from below), or widened because none of its candidates planned, searches the
    whole bin with the draws of the geometric method's search of the same view: the same
    candidates, as a paired comparison wants. A re-pick's new view draws on from the episode's
    generator."""
    import dataclasses

    from fvitgrasp.sim.grasping import GraspSearchSettings

    geometric = GeometricProposer().propose(view, scenario, np.random.default_rng(0), checker).found
    u, v = centre_pixel(view, whole_cloud)
    nothing = HybridProposer(FixedPredictor([u, v, 0.0, 40, 40]), HybridSettings(min_points=5),
                             search=GraspSearchSettings(min_top_down=1.01))
    rng = np.random.default_rng(0)
    fallback = nothing.propose(view, scenario, rng, checker)
    assert fallback.fallback == "no feasible grasp in the detected region"
    np.testing.assert_array_equal(fallback.found.grasps.X_WG, geometric.grasps.X_WG)
    np.testing.assert_array_equal(fallback.found.feasible, geometric.feasible)

    rng = np.random.default_rng(0)
    region = HybridProposer(FixedPredictor([u, v, 0.0, 40, 40]), HybridSettings(min_points=5)).propose(
        view, scenario, rng, checker)
    assert region.fallback == "" and region.found.feasible.any()
    wider = region.widen(view, scenario, rng, checker)
    np.testing.assert_array_equal(wider.found.grasps.X_WG, geometric.grasps.X_WG)
    later = region.widen(dataclasses.replace(view), scenario, np.random.default_rng(5), checker)  # another look
    assert not np.array_equal(later.found.grasps.X_WG[:5], geometric.grasps.X_WG[:5])


@pytest.mark.sim
def test_the_straight_down_search_has_only_the_most_vertical_approaches(view, whole_cloud, scenario, checker):
    """What either method searches after none of its candidates planned: the whole bin, each
    side seed's roll 0 only (its approach the steepest one across its closing axis), and the
    most seeds."""
    from fvitgrasp.sim.grasping import GraspSearchSettings
    from fvitgrasp.sim.proposers import straight_down

    usual = GeometricProposer().propose(view, scenario, np.random.default_rng(0), checker)
    down = straight_down(view, scenario, np.random.default_rng(0), checker)
    assert len(down.p_W) == len(whole_cloud) and down.info == {"search": "straight down"} and not down.fallback
    assert down.found.feasible.any() and down.t_search_s > 0 and down.t_detector_s == 0
    side = ~down.found.grasps.top_face
    assert side.any() and np.all(down.found.grasps.roll[side] == 0)
    # roll 0 starts each side seed's approach as steep as its closing axis allows: steeper,
    # on the whole, than the usual search's, which has tilted rolls among its candidates
    assert np.any(usual.found.grasps.roll[~usual.found.grasps.top_face] != 0)
    assert -down.found.X_WG[:, 2, 1].mean() > -usual.found.X_WG[:, 2, 1].mean()
    assert len(np.unique(down.found.grasps.seed_index)) <= GraspSearchSettings().n_seeds + GraspSearchSettings().n_top_seeds


@pytest.mark.sim
@pytest.mark.slow
def test_one_hybrid_episode_moves_the_object_to_the_other_bin(view, whole_cloud, scenario):
    from fvitgrasp.sim.episode import run_episode

    # the drop is seeded, so the episode sees the scene of the fixture
    u, v = centre_pixel(view, whole_cloud)
    predictor = FixedPredictor([u, v, 0.0, 40, 30])
    rec = run_episode(scenario, HybridProposer(predictor))
    assert rec.method == "hybrid"
    assert rec.success, rec.reason
    assert (rec.source_bin, rec.target_bin) == ("bin1", "bin2")
    assert predictor.calls == rec.n_attempts and rec.n_region_fallbacks == 0
    assert rec.n_points_processed < 0.1 * view.depth.size * rec.n_attempts and rec.t_detector_s > 0
    assert rec.t_method_s == pytest.approx(rec.t_cloud_s + rec.t_detector_s + rec.t_grasp_search_s)


@pytest.mark.sim
@pytest.mark.slow
def test_candidates_that_do_not_plan_widen_to_the_whole_bin(scenario):
    """A proposal none of whose candidates plans (here: moved 2 m out of the robot's reach)
    is widened to the whole bin, and the episode still moves the object."""
    import dataclasses

    from fvitgrasp.sim.episode import run_episode

    class Unreachable:
        name = "hybrid"
        widened = 0

        def propose(self, view, scenario, rng, checker):
            p = GeometricProposer().propose(view, scenario, rng, checker)
            X = p.found.grasps.X_WG.copy()
            X[:, :3, 3] += [2.0, 0.0, 0.0]
            found = dataclasses.replace(p.found, grasps=dataclasses.replace(p.found.grasps, X_WG=X))
            return dataclasses.replace(p, found=found, widen=self.widen)

        def widen(self, view, scenario, rng, checker):
            self.widened += 1
            p = GeometricProposer().propose(view, scenario, rng, checker)
            p.fallback = "no candidate in the detected region plans"
            return p

    proposer = Unreachable()
    rec = run_episode(scenario, proposer)
    assert rec.success, rec.reason
    assert proposer.widened == 1 and rec.n_region_fallbacks == 1
    assert [p["fallback"] for p in rec.proposals] == ["", "no candidate in the detected region plans"]


def test_sim_modules_do_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, fvitgrasp.sim.hybrid, fvitgrasp.sim.proposers, fvitgrasp.sim.synthetic, fvitgrasp.sim.episode; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.sim
def test_cli_hybrid_only_options(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    assert main(["simulate", "--detector", str(tmp_path / "x.safetensors"), "--out", str(tmp_path)]) == 1
    assert "--detector only apply to --method hybrid" in capsys.readouterr().err
    assert main(["simulate", "--region-seeds", "30", "--out", str(tmp_path)]) == 1
    assert "--region-seeds only apply to --method hybrid" in capsys.readouterr().err
    assert main(["simulate", "--method", "hybrid", "--detector", "nonesuch", "--out", str(tmp_path)]) == 1
    assert "unknown pretrained checkpoint 'nonesuch'; known: drake-bin" in capsys.readouterr().err


_CLI_SCRIPT = """
import sys, torch
from fvitgrasp.cli.main import main
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.checkpoint_io import save_checkpoint
from fvitgrasp.models.encoding import encode_targets, input_affine
from fvitgrasp.models.registry import create_model
u, v, tmp, obj, seed = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
img, crop, head = 64, 360, "rect_cossin"
rect = GraspRects([[u, v, 0.0, 40, 20]]).transformed(input_affine((640, 480), img, crop))
target = encode_targets(rect, head, (img, img))[0]
model = create_model("fvit_grasp_tiny", head_type=head, img_size=img)
with torch.no_grad():
    model.head.mlp[-1].weight.zero_()
    model.head.mlp[-1].bias.copy_(torch.as_tensor(target))
ckpt = save_checkpoint(tmp + "/fixed.safetensors", model, {"head_type": head, "img_size": img, "crop_size": crop})
sys.exit(main(["simulate", "--method", "hybrid", "--detector", str(ckpt), "--object", obj, "--seed", seed,
               "--no-pictures", "--no-meshcat", "--out", tmp + "/hybrid"]))
"""


@pytest.mark.sim
@pytest.mark.slow
def test_cli_hybrid_episode_with_a_detector_checkpoint(drake_models, scenario, view, whole_cloud, tmp_path):
    """``simulate --method hybrid --detector CKPT``: a tiny network whose output is fixed to
    a rectangle on the object (bias only), loaded through ``GraspDetector`` by the CLI.

    Run in a fresh process: importing torchvision (its triton import) after VTK has rendered
    in the same process crashes (both bring an LLVM); the CLI loads the detector before it
    renders, which is safe, but this test process has rendered already."""
    import json
    import subprocess
    import sys

    u, v = centre_pixel(view, whole_cloud)
    run = subprocess.run([sys.executable, "-c", _CLI_SCRIPT, str(u), str(v), str(tmp_path), OBJECT, str(SEED)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    (rec,) = json.loads((tmp_path / "hybrid" / "episodes.json").read_text())
    assert rec["method"] == "hybrid" and rec["success"] is True, rec["reason"]
    assert len(rec["proposals"]) >= 1 and rec["n_region_fallbacks"] == 0
    np.testing.assert_allclose(rec["proposals"][0]["rect"][:2], [u, v], atol=1.0)
    summary = json.loads((tmp_path / "hybrid" / "summary_hybrid.json").read_text())
    assert summary["n_episodes"] == 1 and summary["n_fallbacks"] == 0


def test_the_crop_reaches_above_the_rim():
    """The bin's interior box shrinks by the wall and floor margins, and its top lies
    ``above_rim`` over the rim: a cracker box standing on end tops the rim by millimetres."""
    from fvitgrasp.sim.perception import bin_interior_box

    spec = Scenario(OBJECT, SEED).bin("bin1")
    settings = CloudSettings()
    lo, hi = bin_interior_box(spec, settings.wall_margin, settings.floor_margin, settings.above_rim)
    floor = spec.X_WB()[2, 3] + spec.floor_height
    rim = floor + spec.inner_size[2]
    assert settings.above_rim == 0.05
    assert hi[2] == pytest.approx(rim + 0.05) and lo[2] == pytest.approx(floor + settings.floor_margin)
    centre = spec.X_WB()[:3, 3]
    half = np.asarray(spec.inner_size[:2]) / 2 - settings.wall_margin
    np.testing.assert_allclose(np.sort(np.abs(hi[:2] - centre[:2])), np.sort(half), atol=1e-9)
    assert bin_interior_box(spec, settings.wall_margin, settings.floor_margin)[1][2] == pytest.approx(rim)
