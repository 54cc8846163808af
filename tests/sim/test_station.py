"""The station builds from the local models, its cameras render, perception finds the object,
and the Drake-side checks (gripper clearance, IK) answer as geometry says they must."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fvitgrasp.sim.scenario import Scenario

pytestmark = pytest.mark.sim

OBJECT, SEED = "006_mustard_bottle", 3


@pytest.fixture(scope="module")
def scenario():
    return Scenario(OBJECT, SEED)


@pytest.fixture(scope="module")
def settled(drake_models, scenario):
    from fvitgrasp.sim.station import settle_object

    return settle_object(scenario)


@pytest.fixture(scope="module")
def running_station(drake_models, scenario, settled):
    from pydrake.systems.analysis import Simulator

    from fvitgrasp.sim.station import build_station

    station = build_station(scenario, settled, include_picture=False)
    sim = Simulator(station.diagram)
    sim.AdvanceTo(0.2)
    return station, sim


def test_drop_is_seeded_and_lands_in_the_first_bin(drake_models, scenario, settled):
    from fvitgrasp.sim.episode import object_in_bin
    from fvitgrasp.sim.station import random_drop_pose

    a = random_drop_pose(scenario, np.random.default_rng(5))
    b = random_drop_pose(scenario, np.random.default_rng(5))
    c = random_drop_pose(scenario, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_allclose(a[:3, :3].T @ a[:3, :3], np.eye(3), atol=1e-12)
    assert object_in_bin(scenario, "bin1", settled)
    assert not object_in_bin(scenario, "bin2", settled)


def test_a_drop_still_rocking_at_the_settle_time_is_simulated_on_until_it_rests(drake_models):
    """A soup can dropped by whole-bin seed 6708 balances on its rim at 1.5 s and topples at
    1.8 s. Ended at 1.5 s, the station started it there at rest, it fell while the camera
    looked and rolled 10 cm before the gripper closed beside it. The drop now ends lying: a
    scene started from that pose at rest stays where the camera sees it."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from fvitgrasp.sim.scenario import DropSpec
    from fvitgrasp.sim.station import add_scene, settle_object

    scenario = Scenario("005_tomato_soup_can", 6708, drop=DropSpec(distribution="whole-bin"))
    X_WO = settle_object(scenario)
    assert X_WO[2, 3] < 0.05  # lying (its axis horizontal, 3.4 cm radius), not on its rim (6.4 cm)
    builder = DiagramBuilder()
    handles = add_scene(builder, scenario, X_WO=X_WO, with_robot=False)
    sim = Simulator(builder.Build())
    ctx = handles.plant.GetMyContextFromRoot(sim.get_mutable_context())
    sim.AdvanceTo(0.2)  # the look
    p_look = handles.plant.EvalBodyPoseInWorld(ctx, handles.object_body).translation()
    sim.AdvanceTo(3.0)  # about when the fingers close
    p_grasp = handles.plant.EvalBodyPoseInWorld(ctx, handles.object_body).translation()
    assert np.linalg.norm(p_grasp - p_look) < 0.003
    assert np.linalg.norm(p_look - X_WO[:3, 3]) < 0.003


def test_a_drop_reuses_its_diagram_and_ends_where_a_freshly_built_one_does(drake_models, monkeypatch):
    """The bins-and-object diagram of a drop is built once per object (parsing it was ~0.25 s
    a drop); a drop simulated from a fresh context of it must end, to the bit, where the first
    drop of that scene did, even after another object's drop."""
    from fvitgrasp.sim import station
    from fvitgrasp.sim.scenario import DropSpec

    monkeypatch.setattr(station, "_DROP_DIAGRAMS", {})
    can = Scenario("005_tomato_soup_can", 7400, drop=DropSpec(distribution="whole-bin"))
    box = Scenario("004_sugar_box", 7400, drop=DropSpec(distribution="whole-bin"))
    first = station.settle_object(can)          # builds the can's diagram
    other = station.settle_object(box)          # builds the box's
    again = station.settle_object(can)          # the can's, from the cache
    assert len(station._DROP_DIAGRAMS) == 2
    np.testing.assert_array_equal(again, first)
    assert not np.allclose(other, first)
    later = station.settle_object(Scenario("005_tomato_soup_can", 7401, drop=DropSpec(distribution="whole-bin")))
    assert len(station._DROP_DIAGRAMS) == 2 and not np.allclose(later, first)  # another seed, the same diagram
    # the robot's fields do not reach a robotless drop: the same diagram, the same pose
    robot = dataclasses.replace(can, iiwa_home=[0.1] * 7,
                                gripper=dataclasses.replace(can.gripper, open_width=0.09))
    np.testing.assert_array_equal(station.settle_object(robot), first)
    assert len(station._DROP_DIAGRAMS) == 2


def test_station_renders_both_cameras(running_station, scenario):
    from fvitgrasp.sim.perception import render

    station, sim = running_station
    ctx = sim.get_context()
    for cam in scenario.cameras:
        rgb, depth = render(station, ctx, cam.name)
        assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
        assert depth.shape == (480, 640)
        valid = np.isfinite(depth) & (depth > 0)
        assert valid.mean() > 0.9
        # the camera sees the bin floor about a camera height away, walls nearer
        assert 0.4 < np.median(depth[valid]) < 1.2
        assert depth[valid].std() > 0.02
        assert rgb.reshape(-1, 3).std(axis=0).max() > 10


def test_perception_sees_the_object_only_in_its_bin(running_station, settled):
    from fvitgrasp.geometry.camera import backproject, transform_points
    from fvitgrasp.sim.perception import CloudSettings, cloud_from_depth, look, observe_bin, view_cloud

    station, sim = running_station
    obs1 = observe_bin(station, sim.get_context(), "bin1")
    obs2 = observe_bin(station, sim.get_context(), "bin2")
    assert len(obs1.p_W) > 200
    assert len(obs2.p_W) == 0
    # the cloud lies around the object's pose, above the floor, with unit normals
    assert np.linalg.norm(obs1.p_W[:, :2].mean(axis=0) - settled[:2, 3]) < 0.06
    assert obs1.p_W[:, 2].min() > 0.015
    np.testing.assert_allclose(np.linalg.norm(obs1.n_W, axis=1), 1.0, atol=1e-9)
    # normals face the camera
    to_cam = obs1.view.X_WC[:3, 3] - obs1.p_W
    assert np.all(np.einsum("ni,ni->n", obs1.n_W, to_cam) >= 0)
    # the object is visible in the RGB image: its pixels differ from the empty bin's image
    assert np.abs(obs1.view.rgb.astype(int) - obs2.view.rgb.astype(int)).sum(axis=2).max() > 100
    # the one back-projection gives the cloud the plain lift-and-crop does (what a method's
    # view_cloud returns), and the pixels it came from (the dataset's object mask): one per
    # point in the crop, each lifting there
    view = look(station, sim.get_context(), "bin1")
    p_W, n_W, n_raw = cloud_from_depth(view.depth, view.intrinsics, view.X_WC, view.crop_lo_W,
                                       view.crop_hi_W, CloudSettings(), view.depth_range)
    np.testing.assert_array_equal(obs1.p_W, p_W)
    np.testing.assert_array_equal(obs1.n_W, n_W)
    np.testing.assert_array_equal(view_cloud(view)[0], p_W)
    assert obs1.n_points_raw == n_raw == len(obs1.pixels_in_crop) > len(obs1.p_W)
    v, u = np.divmod(obs1.pixels_in_crop, obs1.view.depth.shape[1])
    q_W = transform_points(obs1.view.X_WC, backproject(u, v, obs1.view.depth[v, u], view.intrinsics))
    assert np.all((q_W >= obs1.view.crop_lo_W - 1e-9) & (q_W <= obs1.view.crop_hi_W + 1e-9))


def test_gripper_clearance_check(drake_models, scenario):
    from fvitgrasp.sim.grasping import GripperCollisionChecker

    checker = GripperCollisionChecker(scenario)
    bin1 = scenario.bin("bin1").X_WB()
    down = np.eye(4)
    down[:3, :3] = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # fingers (+y_G) down
    high = down.copy()
    high[:3, 3] = bin1[:3, 3] + [0, 0, 0.6]
    in_floor = down.copy()
    in_floor[:3, 3] = bin1[:3, 3] + [0, 0, 0.1]  # finger tips (0.118 below G) in the floor
    # open fingers closing along x_W straddle the 15 mm wall at x_B = 0.2025: no contact
    straddle = down.copy()
    straddle[:3, 3] = bin1[:3, 3] + [0.2025, 0, 0.25]
    # the same place with the closing axis along y_W puts both fingers into the wall
    on_wall = straddle.copy()
    on_wall[:3, :3] = np.column_stack([[0, 1, 0], [0, 0, -1], [-1, 0, 0]])
    c = checker.clearance(np.stack([high, in_floor, straddle, on_wall]), max_distance=0.02)
    assert c[0] == pytest.approx(0.02)
    assert c[1] < 0
    assert 0 < c[2] < 0.01
    assert c[3] < 0


def test_ik_reaches_a_reachable_pose_and_rejects_an_unreachable_one(drake_models, scenario):
    from fvitgrasp.sim.planner import MotionPlanner

    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    target = planner.X_WG(home + np.array([0.3, 0.2, 0.0, 0.2, 0.0, -0.2, 0.3]))
    q = planner.solve_ik(target, home)
    assert q is not None
    X = planner.X_WG(q)
    assert np.linalg.norm(X[:3, 3] - target[:3, 3]) < 0.004
    assert np.all(q >= planner.q_lower - 1e-6) and np.all(q <= planner.q_upper + 1e-6)
    far = target.copy()
    far[:3, 3] = [2.0, 0.0, 0.5]
    assert planner.solve_ik(far, home) is None


def test_ik_keeps_the_distance_bound_when_the_unconstrained_answer_is_too_close(drake_models, scenario):
    """solve_ik answers from a cheaper solve without the bins' distance constraint when that
    answer is clear; here it is not (open fingers straddling a wall), and the constrained
    solve must still hold the bound."""
    from fvitgrasp.sim.planner import MotionPlanner

    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    straddle = np.eye(4)
    straddle[:3, :3] = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # fingers down
    straddle[:3, 3] = scenario.bin("bin1").X_WB()[:3, 3] + [0.2025, 0, 0.25]  # astride the +x wall
    q_free = planner.solve_ik(straddle, home, min_distance=None)
    assert q_free is not None
    d_free = planner.min_distance(q_free)
    bound = d_free + 0.002  # reachable within the pose tolerances (2 mm, 2 degrees)
    n0 = planner.n_ik
    q = planner.solve_ik(straddle, home, min_distance=bound)
    assert q is not None and planner.n_ik - n0 == 2  # the cheap solve, then the constrained one
    assert planner.min_distance(q) >= bound - 1e-4
    clear = straddle.copy()
    clear[2, 3] += 0.1  # above the rim: the cheap answer stands
    n0 = planner.n_ik
    assert planner.solve_ik(clear, home, min_distance=0.01) is not None and planner.n_ik - n0 == 1


def test_ik_keeps_the_cheap_answer_when_it_holds_the_bound_and_the_constrained_solve_stops_short(
        drake_models, scenario, monkeypatch):
    """Between the bound and the bound plus the constraint's influence distance the cheap
    answer keeps the bound: a constrained solve that stops short (SNOPT's iteration limit)
    must not turn it into "no configuration"; below the bound nothing is returned."""
    from fvitgrasp.sim.planner import IK_INFLUENCE_DISTANCE, MotionPlanner

    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    target = planner.X_WG(home + np.array([0.3, 0.2, 0.0, 0.2, 0.0, -0.2, 0.3]))
    q_free = planner.solve_ik(target, home, min_distance=None)
    assert q_free is not None
    real = planner._solve_ik

    def constrained_fails(X, q_seed, q_guess, pos_tol, theta_tol, min_distance, width, **kw):
        return None if min_distance is not None else real(X, q_seed, q_guess, pos_tol, theta_tol, None, width)

    monkeypatch.setattr(planner, "_solve_ik", constrained_fails)
    bound = 0.003
    monkeypatch.setattr(planner, "min_distance", lambda q, width=None, max_distance=0.05: bound + 0.5 * IK_INFLUENCE_DISTANCE)
    q = planner.solve_ik(target, home, min_distance=bound)
    assert q is not None and np.allclose(q, q_free, atol=1e-6)
    monkeypatch.setattr(planner, "min_distance", lambda q, width=None, max_distance=0.05: bound - 0.001)
    assert planner.solve_ik(target, home, min_distance=bound) is None


def test_a_distance_bounded_ik_stops_after_a_hundred_major_iterations(drake_models, scenario, monkeypatch):
    """A constrained IK that fails ran on for up to 0.2 s (SNOPT's default 1000 major
    iterations) where one that succeeds converges in a few: the distance-bounded solves stop at
    IK_MAJOR_ITERATIONS, the cheap unconstrained ones keep SNOPT's defaults."""
    import pydrake.solvers as solvers

    from fvitgrasp.sim.planner import IK_MAJOR_ITERATIONS, MotionPlanner

    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    straddle = np.eye(4)
    straddle[:3, :3] = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    straddle[:3, 3] = scenario.bin("bin1").X_WB()[:3, 3] + [0.2025, 0, 0.25]  # astride the +x wall
    seen = []
    real_solve = solvers.Solve

    def spy(prog, *args, solver_options=None, **kwargs):
        seen.append(None if solver_options is None else solver_options.options.get("SNOPT", {}))
        return real_solve(prog, *args, solver_options=solver_options, **kwargs)

    monkeypatch.setattr(solvers, "Solve", spy)
    planner.solve_ik(straddle, home, min_distance=0.01)
    assert seen[0] is None  # the cheap solve first, untouched
    assert seen[1:] == [{"Major iterations limit": IK_MAJOR_ITERATIONS}] and IK_MAJOR_ITERATIONS == 100


def test_no_keyframe_leaves_the_arm_on_a_bin_rim(drake_models, scenario, monkeypatch):
    """A grasp beside the wall (gelatin box, seed 2003): the IK's 0.5 mm bound at the grasp,
    meant for the fingers reaching down beside the object, also let the wrist stop 0.5 mm
    above the rim; tracking the plan, link 7 landed on the rim (31 N) and the fingers closed
    2 cm above the box. Every keyframe keeps the arm's links ARM_CLEARANCE from the bins."""
    import fvitgrasp.sim.planner as planner_module
    from fvitgrasp.sim.planner import ARM_CLEARANCE, MotionPlanner

    x = np.array([0.285, -0.958, -0.015])
    y = np.array([-0.004, 0.014, -1.0])
    y /= np.linalg.norm(y)
    x -= (x @ y) * y
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    X[:3, 3] = [0.7123, -0.1692, 0.1438]
    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    names = [b.name for b in scenario.bins]
    monkeypatch.setattr(planner_module, "ARM_CLEARANCE", 0.0)
    before = planner.plan_pick_and_place(X, home, 0.0, names[0], names[1], 0.35)
    assert before.success and planner.arm_distance(before.keyframes["grasp"]) < 0.001  # as found
    monkeypatch.undo()
    plan = planner.plan_pick_and_place(X, home, 0.0, names[0], names[1], 0.35)
    if plan.success:
        for name, q in plan.keyframes.items():
            width = 0.0 if name in ("lift", "preplace", "place") else None
            assert planner.arm_distance(q, width) >= ARM_CLEARANCE, name
    else:
        assert f"the arm comes within {ARM_CLEARANCE * 1e3:g} mm of a bin" in plan.reason


def test_no_plan_presses_the_arm_into_itself(drake_models, monkeypatch):
    """The planner's collision scene filters the robot's own pairs, the station's plant does
    not: a plan for a standing mustard bottle taken from above at 30 degrees (drop seed 4504)
    bent joint 6 to 2.0 rad, links 5 and 7 overlapped by up to 29 mm, and the bottle fell out
    of the gripper while carried. Every keyframe now keeps SELF_CLEARANCE between the links."""
    import dataclasses

    import fvitgrasp.sim.planner as planner_module
    from fvitgrasp.sim.planner import SELF_CLEARANCE, MotionPlanner
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario("006_mustard_bottle", 4504)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution="whole-bin"))
    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    bent = home.copy()
    bent[5] = 1.9
    assert planner.self_distance(home) > SELF_CLEARANCE and planner.self_distance(bent) < 0
    X = np.array([[-0.44744, -0.44934, -0.77323, 0.64013],
                  [0.8943, -0.21935, -0.39003, 0.00398],
                  [0.00564, -0.86601, 0.49999, 0.1864],
                  [0.0, 0.0, 0.0, 1.0]])
    u, _, vt = np.linalg.svd(X[:3, :3])
    X[:3, :3] = u @ vt  # the rounded rotation made orthonormal again
    centre = np.array([0.5777, -0.02098, 0.11462])
    names = [b.name for b in scenario.bins]
    monkeypatch.setattr(planner_module, "SELF_CLEARANCE", -1.0)
    before = planner.plan_pick_and_place(X, home, 0.0, names[0], names[1], 0.45, centre)
    assert before.success and min(planner.self_distance(q) for q in before.keyframes.values()) < -0.02  # as found
    monkeypatch.undo()
    plan = planner.plan_pick_and_place(X, home, 0.0, names[0], names[1], 0.45, centre)
    if plan.success:
        for name, q in plan.keyframes.items():
            width = 0.0 if name in ("lift", "preplace", "place") else None
            assert planner.self_distance(q, width) >= SELF_CLEARANCE, name
    else:
        assert "own links" in plan.reason, plan.reason


def test_a_tilted_grasp_is_carried_turned_rather_than_with_the_wrist_bent_into_itself(drake_models):
    """A standing mustard bottle (the demo's scene, seed 3) taken from above at 30 degrees:
    raised 27 cm at the same tilt, the lift needs joint 6 bent until links 5 and 7 meet. Such
    a plan is refused and says where (``bent_at``); with ``turn=True`` the keyframes away from
    the object may turn the gripper up to CARRY_TILT_DEG instead, while the approach, the
    grasp and the place keep their poses (2 degrees)."""
    from fvitgrasp.sim.planner import CARRY_TILT_DEG, SELF_CLEARANCE, TURNABLE, MotionPlanner
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario("006_mustard_bottle", 3)
    planner = MotionPlanner(scenario)
    home = np.array(scenario.iiwa_home)
    X = np.array([[-0.70327, -0.35239, 0.61744, 0.58657],
                  [-0.71091, 0.35474, -0.60726, -0.07925],
                  [-0.00504, -0.86601, -0.49999, 0.19388],
                  [0.0, 0.0, 0.0, 1.0]])
    u, _, vt = np.linalg.svd(X[:3, :3])
    X[:3, :3] = u @ vt
    centre = np.array([0.54086, -0.0383, 0.11292])
    names = [b.name for b in scenario.bins]
    held = planner.plan_pick_and_place(X, home, 0.0, names[0], names[1], 0.459, centre)
    assert not held.success and "own links" in held.reason and held.bent_at == "lift"
    plan = planner.plan_pick_and_place(X, home, 0.0, names[0], names[1], 0.459, centre, turn=True)
    assert plan.success, plan.reason

    from fvitgrasp.sim.episode import rotation_angle_deg

    turned = {name: rotation_angle_deg(planner.X_WG(q), plan.poses[name]) for name, q in plan.keyframes.items()}
    for name, q in plan.keyframes.items():
        width = 0.0 if name in ("lift", "preplace", "place") else None
        assert planner.self_distance(q, width) >= SELF_CLEARANCE - 1e-4, name
        limit = CARRY_TILT_DEG if name in TURNABLE else 2.0
        assert turned[name] <= limit + 0.1, (name, turned[name])
    assert turned["lift"] > 2.5  # it did turn


def test_a_set_down_out_of_reach_is_refused_before_the_lift_is_solved(drake_models):
    """A sugar box leaning on the far wall (drop seed 7906) taken from above at 53 degrees:
    the grasp is reachable, its set-down in the middle of the other bin is not, for either
    symmetric version. The place's configuration depends on the grasp's alone, so it is
    solved right after it: the candidate is refused without solving the lift and the
    pre-place (10 IK solves instead of 14). The shoulder-wrist reach test (sim.reach) refuses
    the same set-down before any solve: its wrist would sit nearer the shoulder than the
    elbow bends."""
    from fvitgrasp.sim.planner import MotionPlanner
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario("004_sugar_box", 7906)
    planner = MotionPlanner(scenario)
    reach, planner.reach = planner.reach, None  # first the IK alone
    X = np.array([[-0.596833, 0.80233, -0.007544, 0.626627],
                  [0.004502, -0.006053, -0.999972, -0.041732],
                  [-0.802353, -0.59685, 0.0, 0.164751],
                  [0.0, 0.0, 0.0, 1.0]])
    u, _, vt = np.linalg.svd(X[:3, :3])
    X[:3, :3] = u @ vt
    centre = np.array([0.71298, -0.03885, 0.06235])
    names = [b.name for b in scenario.bins]
    solved = []
    configuration = planner._configuration

    def record(name, *args):
        solved.append(name)
        return configuration(name, *args)

    planner._configuration = record
    plan = planner.plan_pick_and_place(X, np.array(scenario.iiwa_home), 0.2, names[0], names[1], 0.4348, centre)
    assert not plan.success and plan.reason == "inverse kinematics found no place configuration"
    assert solved == ["pregrasp", "grasp", "place"] * 2  # both versions, neither lift nor pre-place
    assert plan.n_ik_solves <= 10
    planner.reach = reach
    solved.clear()
    plan = planner.plan_pick_and_place(X, np.array(scenario.iiwa_home), 0.2, names[0], names[1], 0.4348, centre)
    assert not plan.success and plan.reason.startswith("the place pose is out of the arm's reach: its wrist")
    assert solved == [] and plan.n_ik_solves == 0


def test_the_object_is_carried_slower_than_the_empty_arm_moves(drake_models):
    """A swing across at half the joint speed limits turned a mustard bottle held 2 cm off its
    middle out of the pads (drop seed 5100, both methods). The segments that move the object
    held (to the lift, across, down to the place) keep to ``carry_speed_fraction``; the empty
    arm's to ``max_joint_speed_fraction``."""
    import dataclasses

    from fvitgrasp.sim.planner import MotionPlanner
    from fvitgrasp.sim.scenario import Scenario

    X = np.eye(4)
    X[:3, :3] = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # straight down
    X[:3, 3] = [0.58, 0.0, 0.20]
    durations = {}
    for carry in (0.3, 0.5):
        scenario = Scenario("004_sugar_box", 0)
        scenario = dataclasses.replace(scenario, timings=dataclasses.replace(scenario.timings,
                                                                             carry_speed_fraction=carry))
        planner = MotionPlanner(scenario)
        names = [b.name for b in scenario.bins]
        plan = planner.plan_pick_and_place(X, np.array(scenario.iiwa_home), 0.0, names[0], names[1], 0.40)
        assert plan.success, plan.reason
        t = plan.times
        durations[carry] = (t["preplace"] - t["lift"], t["pregrasp"])
    across_slow, to_pregrasp_slow = durations[0.3]
    across_fast, to_pregrasp_fast = durations[0.5]
    assert across_slow == pytest.approx(across_fast * 0.5 / 0.3, rel=0.02)  # peak speed bound by the fraction
    assert to_pregrasp_slow == pytest.approx(to_pregrasp_fast)  # the empty arm is as fast as before
