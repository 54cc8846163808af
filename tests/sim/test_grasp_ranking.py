"""The numpy terms that filter and rank grasp candidates, on a box of known size."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.gripper import WSG_50
from fvitgrasp.sim.grasping import GraspSearchSettings, bin_obstacle_boxes, closing_extent, lever_arm, points_in_G
from fvitgrasp.sim.scenario import Scenario

pytestmark = pytest.mark.sim


def _box_cloud(size=(0.06, 0.10, 0.04), centre=(0.5, 0.0, 0.035), step=0.004):
    """Points on the top face and the four sides of an axis-aligned box."""
    sx, sy, sz = np.asarray(size) / 2
    g = np.arange(-1, 1 + 1e-9, step / max(size))
    pts = []
    for u in g:
        for v in g:
            pts.append([u * sx, v * sy, sz])
            pts += [[sx, u * sy, v * sz], [-sx, u * sy, v * sz], [u * sx, sy, v * sz], [u * sx, -sy, v * sz]]
    return np.unique(np.round(np.array(pts), 6), axis=0) + np.asarray(centre)


def _top_down(p_pads_W, closing_W=(1.0, 0.0, 0.0)):
    """X_WG approaching straight down with the pads' middle at ``p_pads_W``."""
    x = np.asarray(closing_W, float)
    y = np.array([0.0, 0.0, -1.0])
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    y_pad = WSG_50.finger_tip_y - WSG_50.contact_length / 2
    X[:3, 3] = np.asarray(p_pads_W, float) - y_pad * y
    return X


def test_lever_arm_is_the_horizontal_offset_across_the_closing_axis():
    cloud = _box_cloud()
    c = cloud.mean(axis=0)
    through = _top_down([c[0], c[1], 0.05])
    along = _top_down([c[0] + 0.02, c[1], 0.05])   # shifted along the closing axis: no torque
    across = _top_down([c[0], c[1] + 0.03, 0.05])  # shifted across it: 3 cm lever arm
    la = lever_arm(np.stack([through, along, across]), c, WSG_50)
    np.testing.assert_allclose(la, [0.0, 0.0, 0.03], atol=1e-9)


def test_closing_extent_sees_the_box_between_the_fingers_only():
    cloud = _box_cloud()
    c = cloud.mean(axis=0)
    straddle = _top_down([c[0], c[1], 0.04])                # fingers either side of the 6 cm width
    beside = _top_down([c[0], c[1] + 0.2, 0.04])            # nothing between the fingers
    ext = closing_extent(np.stack([straddle, beside]), cloud, WSG_50)
    assert ext[0] == pytest.approx(0.06, abs=1e-6)
    assert ext[1] == 0.0


def test_bin_obstacles_enclose_the_interior():
    spec = Scenario("004_sugar_box", 0).bins[1]  # yawed by -90 degrees
    boxes = bin_obstacle_boxes(spec)
    assert boxes.shape == (5, 2, 3)
    centre = spec.X_WB()[:3, 3]
    inside = centre + [0.0, 0.0, 0.1]
    assert not np.any(np.all((inside >= boxes[:, 0]) & (inside <= boxes[:, 1]), axis=1))
    # the interior is 0.39 (bin x, world y after the yaw) by 0.53 (world x) between the walls
    floor = boxes[0]
    np.testing.assert_allclose(floor[1, :2] - floor[0, :2], [0.53 + 0.03, 0.39 + 0.03], atol=1e-9)



def test_bin_obstacles_follow_a_moved_bin_and_cannot_be_written():
    """The boxes are computed once per bin geometry: a bin moved (its spec edited in place)
    gets boxes moved with it, and the shared array refuses writes."""
    import copy

    spec = copy.deepcopy(Scenario("004_sugar_box", 0).bins[0])
    before = bin_obstacle_boxes(spec)
    spec.pose.xyz = [spec.pose.xyz[0] + 0.1, spec.pose.xyz[1], spec.pose.xyz[2] - 0.02]
    after = bin_obstacle_boxes(spec)
    np.testing.assert_allclose(after - before, np.broadcast_to([0.1, 0.0, -0.02], before.shape), atol=1e-12)
    spec.inner_size = [0.3, 0.53, 0.21]
    assert not np.allclose(bin_obstacle_boxes(spec), after)
    with pytest.raises(ValueError):
        before[0, 0, 0] = 1.0

def _box_standing_in_bin1():
    """(scenario, bin1, cloud, normals, checker): a 5 x 9 x 8 cm box's seen faces standing in
    the middle of bin1, outward normals, and a Drake gripper checker for the scenario."""
    from fvitgrasp.geometry.pointcloud import estimate_normals
    from fvitgrasp.sim.grasping import GripperCollisionChecker

    scenario = Scenario("004_sugar_box", 0)
    bin1 = scenario.bins[0]
    floor_z = bin1.X_WB()[2, 3] + bin1.floor_height
    cloud = _box_cloud(size=(0.05, 0.09, 0.08), centre=bin1.X_WB()[:3, 3] + [0.0, 0.0, bin1.floor_height + 0.04])
    cloud = cloud[cloud[:, 2] > floor_z + 0.004]
    normals = estimate_normals(cloud, 12, viewpoint_W=cloud.mean(axis=0) + [0.0, 0.0, 1.0])
    return scenario, bin1, cloud, normals, GripperCollisionChecker(scenario)


def test_search_stops_after_max_feasible_with_the_same_best_candidates(drake_models):
    from fvitgrasp.sim.grasping import search_grasps

    scenario, bin1, cloud, normals, checker = _box_standing_in_bin1()
    calls = []
    clearance = checker.clearance
    checker.clearance = lambda X, **kw: (calls.append(len(X)), clearance(X, **kw))[1]

    every = search_grasps(cloud, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                          settings=GraspSearchSettings(max_feasible=None))
    n_every = sum(calls)
    calls.clear()
    first = search_grasps(cloud, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                          settings=GraspSearchSettings(max_feasible=8))
    assert every.feasible.sum() > 24, "the box must offer many feasible grasps for this test"
    assert 8 <= first.feasible.sum() < every.feasible.sum()  # it stops after the chunk reaching 8
    np.testing.assert_array_equal(first.X_WG[:8], every.X_WG[:8])  # the planner's 8, best first
    assert sum(calls) < n_every / 2
    assert np.isnan(first.clearance).sum() > 0  # the rest were never checked


def test_among_the_planners_candidates_one_clear_of_the_walls_goes_first(drake_models):
    """Gelatin box 3105 (hybrid): the first candidate lay within the IK's influence distance
    of a wall, and its constrained solve took 0.13 s of the episode's 0.17 s of planning.
    Among the first max_feasible, a grasp clear of that distance goes before a nearly as
    good one beside a wall; the set of those first candidates does not change."""
    from fvitgrasp.sim.grasping import search_grasps

    scenario, bin1, cloud, normals, checker = _box_standing_in_bin1()
    plain = search_grasps(cloud, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                          settings=GraspSearchSettings(near_wall_weight=0.0))
    best = plain.X_WG[0]
    # make the best-ranked pose (alone) look 1 cm from a wall: inside the IK's influence distance
    clearance = checker.clearance
    checker.clearance = lambda X, **kw: np.where(
        np.all(np.isclose(np.asarray(X).reshape(-1, 4, 4), best), axis=(1, 2)), 0.01, clearance(X, **kw))
    weighted = search_grasps(cloud, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                             settings=GraspSearchSettings())
    unweighted = search_grasps(cloud, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                               settings=GraspSearchSettings(near_wall_weight=0.0))
    np.testing.assert_array_equal(unweighted.X_WG[0], best)  # by score alone it stays first
    assert not np.allclose(weighted.X_WG[0], best)  # beside the "wall" it is tried later ...
    assert any(np.allclose(X, best) for X in weighted.X_WG[:8])  # ... but still among the 8
    first8 = lambda r: sorted(map(tuple, np.round(r.X_WG[:8].reshape(8, -1), 9)))  # noqa: E731
    assert first8(weighted) == first8(unweighted)


def test_candidates_whose_pads_close_above_the_object_are_dropped(drake_models, monkeypatch):
    """A sugar box lying flat (seed 2005 of the whole-bin drops): all 8 candidates the search
    passed were straight-down grasps whose pads ended at the box's top face (under 1 mm of
    pad below it), and the fingers closed on nothing, three times. Such candidates are
    dropped; here the sampler is made to offer one like them and one that reaches down."""
    import fvitgrasp.sim.grasping as grasping
    from fvitgrasp.geometry.antipodal import AntipodalGrasps
    from fvitgrasp.sim.grasping import GraspSearchSettings, GripperCollisionChecker, grip_depth, search_grasps

    scenario = Scenario("004_sugar_box", 0)
    bin1 = scenario.bins[0]
    top_z = bin1.X_WB()[2, 3] + bin1.floor_height + 0.043
    cloud = _box_cloud(size=(0.084, 0.17, 0.043), centre=bin1.X_WB()[:3, 3] + [0.0, 0.0, bin1.floor_height + 0.0215])
    normals = np.tile([0.0, 0.0, 1.0], (len(cloud), 1))
    c = cloud.mean(axis=0)
    # pads' middle 9.7 mm above the top: 0.8 mm of pad below it (as found); and 2 cm into it
    shallow = _top_down([c[0], c[1], top_z + 0.0097])
    deep = _top_down([c[0], c[1], top_z - 0.02])
    X = np.stack([shallow, deep])
    offered = AntipodalGrasps(X, np.ones(2), np.ones(2), np.ones(2), np.zeros(2), np.full(2, 0.084),
                              np.full(2, 10), np.zeros(2, int), np.zeros(2), np.zeros(2), np.ones(2, bool), 2)
    monkeypatch.setattr(grasping, "sample_antipodal_grasps", lambda *a, **k: offered)
    overlap = grip_depth(X, cloud, WSG_50) + WSG_50.contact_length / 2
    np.testing.assert_allclose(overlap, [0.0008, 0.0305], atol=1e-4)
    checker = GripperCollisionChecker(scenario)
    kept = {}
    for name, settings in (("unfiltered", GraspSearchSettings(min_pad_overlap=-np.inf)), ("default", None)):
        found = search_grasps(cloud, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                              settings=settings)
        kept[name] = sorted({round(float(z), 4) for z in found.X_WG[:, 2, 3]})  # (side and top calls)
    assert len(kept["unfiltered"]) == 2  # both clear the bins: only the new rule tells them apart
    assert kept["default"] == [round(float(deep[2, 3]), 4)]


def test_grip_depth_tells_a_pinch_on_the_top_edge_from_a_grip_down_the_sides():
    from fvitgrasp.sim.grasping import grip_depth

    cloud = _box_cloud()  # top face at z = 0.055
    c = cloud.mean(axis=0)
    deep = _top_down([c[0], c[1], 0.035])     # pads' middle 2 cm below the top
    pinch = _top_down([c[0], c[1], 0.053])    # pads' middle 2 mm below the top
    above = _top_down([c[0], c[1], 0.2])      # nothing between the fingers
    d = grip_depth(np.stack([deep, pinch, above]), cloud, WSG_50)
    np.testing.assert_allclose(d[:2], [0.02, 0.002], atol=1e-6)
    assert d[2] == -np.inf


def test_narrow_axis_of_an_elongated_footprint_and_none_for_a_round_one():
    from fvitgrasp.sim.grasping import axis_misalignment, narrow_axis

    yaw = 0.6
    long_W = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    cloud = _box_cloud(size=(0.16, 0.06, 0.05), centre=(0.0, 0.0, 0.0))
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    a = narrow_axis(cloud @ R.T)
    assert abs(a @ long_W) < 1e-6 and abs(a[2]) == 0  # across the long side
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    can = np.column_stack([0.03 * np.cos(t), 0.03 * np.sin(t), np.zeros_like(t)])
    assert narrow_axis(can) is None
    along, across = _top_down([0, 0, 0.1], long_W), _top_down([0, 0, 0.1], a)
    diagonal = _top_down([0, 0, 0.1], (long_W + a) / np.sqrt(2))
    np.testing.assert_allclose(axis_misalignment(np.stack([across, diagonal, along]), a),
                               [0.0, np.sqrt(0.5), 1.0], atol=1e-9)


def test_seed_counts_follow_the_cloud_size_between_the_bounds():
    from fvitgrasp.sim.grasping import GraspSearchSettings, seed_counts

    s = GraspSearchSettings()
    assert seed_counts(1000, s) == (120, 24)   # a whole bin's object: the maxima
    assert seed_counts(5000, s) == (120, 24)
    assert seed_counts(500, s) == (60, 12)     # a detected region: the same density
    assert seed_counts(50, s) == (30, 6)       # never fewer than min_seeds
    assert seed_counts(500, GraspSearchSettings(seeds_per_point=None)) == (120, 24)


def test_synthetic_labels_keep_the_search_the_shipped_data_was_made_with():
    from fvitgrasp.sim.synthetic import LABEL_SEARCH

    assert LABEL_SEARCH.max_feasible is None and LABEL_SEARCH.seeds_per_point is None
    assert (LABEL_SEARCH.n_seeds, LABEL_SEARCH.n_top_seeds, LABEL_SEARCH.clearance) == (120, 0, 0.003)
    assert LABEL_SEARCH.depth_weight == 0 and LABEL_SEARCH.axis_weight == 0 == LABEL_SEARCH.top_face_axis_weight
    assert LABEL_SEARCH.min_pad_overlap == -np.inf  # the pad-overlap filter came after that data
    assert not LABEL_SEARCH.jaws_clear and GraspSearchSettings().jaws_clear  # so did the wall-between-jaws check
    assert LABEL_SEARCH.landing_depth == 0 < GraspSearchSettings().landing_depth  # and the landing check


def test_a_re_pick_skips_grasps_like_the_one_that_failed():
    from fvitgrasp.sim.episode import repeats_a_failure

    failed = _top_down([0.5, 0.0, 0.05])
    flipped = failed.copy()
    flipped[:3, 0] *= -1  # the same grasp, turned by pi about the approach
    nearby = _top_down([0.51, 0.0, 0.05])
    turned = _top_down([0.5, 0.0, 0.05], closing_W=(0.0, 1.0, 0.0))
    beside = _top_down([0.55, 0.0, 0.05])
    assert repeats_a_failure(flipped, [failed]) and repeats_a_failure(nearby, [failed])
    assert not repeats_a_failure(turned, [failed]) and not repeats_a_failure(beside, [failed])
    assert not repeats_a_failure(failed, [])


def test_a_finger_landing_on_the_object_beyond_a_cropped_cloud_is_dropped(drake_models, monkeypatch):
    """A gelatin box lying flat (seed 2003 of the whole-bin drops): the detected region held a
    strip of its top face off the box's middle, the search centred a grasp on that strip, and
    a finger came down on the box's top outside the region (the box flipped). The look's
    sparse points of the whole object (``context_W``) rule such candidates out."""
    import fvitgrasp.sim.grasping as grasping
    from fvitgrasp.geometry.antipodal import AntipodalGrasps
    from fvitgrasp.sim.grasping import GripperCollisionChecker, gripper_hits_points, search_grasps

    scenario = Scenario("009_gelatin_box", 0)
    bin1 = scenario.bins[0]
    top_z = bin1.X_WB()[2, 3] + bin1.floor_height + 0.027
    centre = bin1.X_WB()[:3, 3] + [0.0, 0.0, bin1.floor_height + 0.0135]
    box = _box_cloud(size=(0.073, 0.089, 0.027), centre=centre, step=0.003)
    strip = box[np.abs(box[:, 1] - centre[1] - 0.027) < 0.012]  # the region: a band off the middle
    middle = [centre[0], centre[1] + 0.027, top_z - 0.008]
    along = _top_down(middle, closing_W=(0.0, 1.0, 0.0))  # its -y finger comes down on the box
    across = _top_down(middle, closing_W=(1.0, 0.0, 0.0))
    X = np.stack([along, across])
    approach = scenario.gripper.pregrasp_distance
    assert gripper_hits_points(X, box, WSG_50, approach).tolist() == [True, False]
    assert gripper_hits_points(X, strip, WSG_50, approach).tolist() == [False, False]  # blind to it
    offered = AntipodalGrasps(X, np.ones(2), np.ones(2), np.ones(2), np.zeros(2), np.full(2, 0.024),
                              np.full(2, 10), np.zeros(2, int), np.zeros(2), np.zeros(2), np.ones(2, bool), 2)
    monkeypatch.setattr(grasping, "sample_antipodal_grasps", lambda *a, **k: offered)
    normals = np.tile([0.0, 0.0, 1.0], (len(strip), 1))
    checker = GripperCollisionChecker(scenario)
    kept = {}
    for name, context in (("region only", None), ("with the look's points", box)):
        found = search_grasps(strip, normals, scenario, bin1.name, np.random.default_rng(0), checker,
                              context_W=context)
        kept[name] = {round(float(a), 3) for a in found.X_WG[:, 1, 0]}  # x_G's y component
    assert kept["region only"] == {0.0, 1.0}
    assert kept["with the look's points"] == {0.0}


def test_points_in_G_is_the_inverse_pose_applied_to_each_point():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    X_WG = np.tile(np.eye(4), (7, 1, 1))
    X_WG[:, :3, :3] = Rotation.random(7, random_state=5).as_matrix()
    X_WG[:, :3, 3] = rng.normal(size=(7, 3))
    p_W = rng.normal(size=(11, 3))
    P = points_in_G(X_WG, p_W)
    assert P.shape == (7, 11, 3)
    for k in range(7):
        expected = (np.linalg.inv(X_WG[k]) @ np.column_stack([p_W, np.ones(11)]).T).T[:, :3]
        np.testing.assert_allclose(P[k], expected, atol=1e-12)


@pytest.mark.sim
def test_a_thin_box_on_edge_seen_from_above_is_closed_along_its_narrow_axis(drake_models):
    """Gelatin box 4107 (whole-bin drops): standing on edge 4.5 cm from a wall, the camera saw
    only its 3 x 7 cm top; every candidate was a straight-down one, blind to the sides, and
    the ranking took one 34 degrees off the narrow axis through the middle (no lever arm)
    over one along it 1.5 cm off the middle. Closed across that diagonal on the box's
    corners, the box turned in the pads and fell out while carried (both methods). Along the
    narrow axis it is carried to the other bin."""
    import dataclasses

    from fvitgrasp.sim import perception
    from fvitgrasp.sim.proposers import GeometricProposer
    from fvitgrasp.sim.station import build_scene_diagram, settle_object
    from fvitgrasp.sim.synthetic import _Scene

    scenario = Scenario("009_gelatin_box", 4107)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution="whole-bin"))
    X_WO = settle_object(scenario)
    thin_W = X_WO[:3, 2]  # the box's 2.8 cm axis
    assert abs(thin_W[2]) < 0.05 and abs(X_WO[2, 1]) > 0.99, "the box no longer stands on edge here"
    diagram, _, _ = build_scene_diagram(scenario, X_WO, include_picture=False)
    view = perception.look(_Scene(diagram, scenario), diagram.CreateDefaultContext(), "bin1")
    from fvitgrasp.sim.grasping import GripperCollisionChecker

    checker = GripperCollisionChecker(scenario)

    def first_off_axis(search):
        found = GeometricProposer(search=search).propose(view, scenario, np.random.default_rng(0), checker).found
        x = found.grasps.X_WG[found.order[0], :3, 0]
        return np.degrees(np.arccos(min(1.0, abs(float(x @ thin_W)))))

    assert first_off_axis(None) < 5.0
    assert first_off_axis(GraspSearchSettings(top_face_axis_weight=1.0)) > 20.0  # the diagonal, before


def test_footprint_centre_finds_the_middle_of_a_box_seen_from_one_side():
    """A camera looking down at an angle sees the top face and two sides: the points' mean
    leans towards that side, the footprint's middle does not (the lever-arm term's centre)."""
    from fvitgrasp.sim.grasping import footprint_centre

    size, centre = np.array([0.09, 0.17, 0.04]), np.array([0.6, -0.1, 0.02])
    yaw = np.deg2rad(35.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    full = _box_cloud(size=size, centre=(0.0, 0.0, 0.0), step=0.003)
    s = size / 2
    seen = full[(full[:, 2] > s[2] - 1e-9) | (full[:, 0] > s[0] - 1e-9) | (full[:, 1] > s[1] - 1e-9)]
    p_W = seen @ R.T + centre
    assert np.linalg.norm(p_W.mean(axis=0)[:2] - centre[:2]) > 0.008  # the mean leans to the seen sides
    c = footprint_centre(p_W)
    assert c.shape == (3,)
    np.testing.assert_allclose(c[:2], centre[:2], atol=0.002)
    assert footprint_centre(p_W[:2]).shape == (3,)  # too few points for axes: their mean


def test_a_finger_coming_down_on_the_object_is_told_from_one_beside_it():
    """A 19 cm bottle-sized box closed along its length from above (fingertips 3 mm over its
    top) has the box right under both fingers; closed across its 8 cm width, with the pads
    beside it, nothing is under them (the floor is not in the cloud)."""
    from fvitgrasp.sim.grasping import fingers_land_on_points

    cloud = _box_cloud(size=(0.19, 0.08, 0.05), centre=(0.5, 0.0, 0.025))
    tip_to_pads = WSG_50.contact_length / 2
    along = _top_down([0.5, 0.0, 0.05 + 0.003 + tip_to_pads])            # tips 3 mm above the top
    across = _top_down([0.5, 0.0, 0.02], closing_W=(0.0, 1.0, 0.0))      # pads beside the sides
    lands = fingers_land_on_points(np.stack([along, across]), cloud, WSG_50, depth=0.02)
    assert lands.tolist() == [True, False]
    # only what lies within the depth counts: 3 mm of air is inside 2 cm, not inside 2 mm
    assert not fingers_land_on_points(along[None], cloud, WSG_50, depth=0.002)[0]


def test_candidates_landing_on_the_object_go_after_every_other_feasible_one():
    from fvitgrasp.sim.grasping import feasible_first

    feasible = np.array([True, True, False, True, True, False])
    lands = np.array([True, False, False, False, True, True])
    score = np.array([5.0, 1.0, 9.0, 3.0, 4.0, 8.0])
    # feasible and clear by score (3, 1), then feasible but landing by score (0, 4), then the rest
    assert feasible_first(feasible, lands, score).tolist() == [3, 1, 0, 4, 2, 5]
    assert feasible_first(feasible, np.zeros(6, bool), score).tolist() == [0, 4, 3, 1, 2, 5]
