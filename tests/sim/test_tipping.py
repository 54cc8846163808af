"""Tipping an object away from the bin wall that leaves no room for a finger beside it."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.sim.scenario import Scenario
from fvitgrasp.sim.tipping import TipSettings, blocking_wall, tip_move

BIN = Scenario("004_sugar_box", 0).bins[0]  # bin1: centre (0.58, 0), inner 0.39 x 0.53, floor at z 0.015
FLOOR_Z = BIN.X_WB()[2, 3] + BIN.floor_height


def _box_points(x_range, y_range, height, step=0.004):
    """The top and the four sides of an axis-aligned box on bin1's floor, as the look's points."""
    xs = np.arange(x_range[0], x_range[1] + 1e-9, step)
    ys = np.arange(y_range[0], y_range[1] + 1e-9, step)
    zs = np.arange(FLOOR_Z, FLOOR_Z + height + 1e-9, step)
    top = np.array([(x, y, FLOOR_Z + height) for x in xs for y in ys])
    sides = [(x, y, z) for z in zs for x in xs for y in (y_range[0], y_range[1])]
    sides += [(x, y, z) for z in zs for y in ys for x in (x_range[0], x_range[1])]
    return np.vstack([top, np.array(sides)])


# bin1's +x wall is at x = 0.58 + 0.195 = 0.775
def test_a_box_along_a_wall_is_blocked_by_it_and_tipped_away_from_it():
    pts = _box_points((0.765 - 0.05, 0.765), (-0.09, 0.09), 0.09)  # 10 mm from the wall, long side along it
    gap, away, name = blocking_wall(pts, BIN)
    assert name == "bin1's +x wall" and gap == pytest.approx(0.010, abs=1e-6)
    np.testing.assert_allclose(away, [-1, 0, 0], atol=1e-9)

    s = TipSettings()
    move = tip_move(pts, BIN, s)
    assert move.wall == name and move.press == s.press_depths[0]
    assert move.height == pytest.approx(0.09, abs=1e-6)
    assert move.along_wall == pytest.approx(0.18, abs=1e-6)  # longer than anything closes on along it
    np.testing.assert_allclose(move.pivot_W, [0.715, 0.0, FLOOR_Z], atol=1e-9)  # room-side bottom edge
    from fvitgrasp.geometry.gripper import WSG_50

    tip_y = WSG_50.finger_tip_y  # the fingertips along the approach axis
    tips = np.array([X[:3, 3] + tip_y * X[:3, 1] for X in move.poses])
    for X in move.poses:  # straight down, closing along the wall
        np.testing.assert_allclose(X[:3, 1], [0, 0, -1], atol=1e-9)
        assert abs(X[1, 0]) == pytest.approx(1.0)
    sweep = tips[2:-1]
    assert len(sweep) == s.n_steps + 1
    # first press: inside the room-side top edge, below the seen top
    np.testing.assert_allclose(sweep[0], [0.715 + s.inset, 0, FLOOR_Z + 0.09 - s.press_depths[0]], atol=1e-9)
    # the sweep keeps its distance from the pivot and moves away from the wall, ending lower
    # (the press point, on the wall side of the pivot, first rises a little as the top turns)
    radius = np.linalg.norm(sweep - move.pivot_W, axis=1)
    np.testing.assert_allclose(radius, radius[0], atol=1e-9)
    assert np.all(np.diff(sweep[:, 0]) < 0) and sweep[-1, 2] < sweep[0, 2] - 0.03
    assert sweep[-1, 0] < 0.715 - 0.05 and sweep[-1, 2] > FLOOR_Z + 0.01  # well past the edge, above the floor
    assert tips[0, 2] > sweep[0, 2] + 0.05 and tips[-1, 2] > sweep[-1, 2] + 0.05  # come from above, rise after
    assert move.describe().startswith("tipped away from bin1's +x wall (10 mm from it")


def test_a_harder_press_reaches_deeper():
    pts = _box_points((0.715, 0.765), (-0.09, 0.09), 0.09)
    soft, hard = tip_move(pts, BIN, press=0.010), tip_move(pts, BIN, press=0.015)
    assert soft.poses[2][2, 3] - hard.poses[2][2, 3] == pytest.approx(0.005)


def test_no_wall_blocks_an_object_with_room_for_a_finger_beside_its_narrow_side():
    # its short end against the wall: the fingers close across its narrow side, along the wall
    end_on = _box_points((0.765 - 0.18, 0.765), (-0.025, 0.025), 0.09)
    assert blocking_wall(end_on, BIN) is None and tip_move(end_on, BIN) is None
    # 4 cm from every wall
    free = _box_points((0.60, 0.65), (-0.09, 0.09), 0.09)
    assert blocking_wall(free, BIN) is None
    assert blocking_wall(free[:2], BIN) is None  # too few points to say


def test_a_wall_with_room_for_a_finger_but_not_for_the_palm_blocks_the_object():
    """A soup can lying 41 mm from the -y wall (seed 6804 after a first tip), its 6.7 cm
    diameter across: a finger fits beside it, the 14.6 cm palm of a grasp across it does not."""
    from fvitgrasp.geometry.gripper import WSG_50

    y_wall = -0.265
    can = _box_points((0.50, 0.60), (y_wall + 0.041, y_wall + 0.041 + 0.067), 0.067)
    assert blocking_wall(can, BIN) is None  # fingers only: 41 mm > 25 mm
    reach = WSG_50.body_size[0] / 2 + TipSettings().palm_clearance
    gap, away, name = blocking_wall(can, BIN, palm_reach=reach)
    assert name == "bin1's -y wall" and gap == pytest.approx(0.041, abs=1e-6)
    move = tip_move(can, BIN)
    assert move is not None and move.wall == name
    # 55 mm from the wall the palm fits across it (73 + 10 mm from its middle, 33.5 + 55 mm away)
    clear = _box_points((0.50, 0.60), (y_wall + 0.055, y_wall + 0.055 + 0.067), 0.067)
    assert blocking_wall(clear, BIN, palm_reach=reach) is None and tip_move(clear, BIN) is None


def test_whether_a_tipped_object_would_land_graspable():
    from fvitgrasp.geometry.gripper import WSG_50

    # a cracker box on its side against the wall: tipped, it would lie flat, 16 x 21 cm
    standing = tip_move(_box_points((0.765 - 0.06, 0.765), (-0.105, 0.105), 0.16), BIN)
    assert standing.top_height == pytest.approx(0.16) and standing.along_wall == pytest.approx(0.21)
    assert not standing.lands_within(WSG_50.pad_gap())
    # a bottle on its narrow side lands on its broad one, 9.4 cm across: graspable
    bottle = tip_move(_box_points((0.765 - 0.05, 0.765), (-0.095, 0.095), 0.094), BIN)
    assert bottle.lands_within(WSG_50.pad_gap())


def test_a_round_object_is_blocked_by_any_near_wall():
    ang = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    r, cx, cy = 0.033, 0.58, -0.265 + 0.012 + 0.033  # a standing can 12 mm from the -y wall
    pts = np.array([(cx + r * np.cos(a), cy + r * np.sin(a), FLOOR_Z + z) for a in ang
                    for z in np.linspace(0, 0.1, 10)])
    gap, away, name = blocking_wall(pts, BIN)
    assert name == "bin1's -y wall" and gap == pytest.approx(0.012, abs=1e-3)
    np.testing.assert_allclose(away, [0, 1, 0], atol=1e-9)


@pytest.mark.parametrize("kwargs, message", [
    ({"press_depths": ()}, "press_depths"), ({"sweep_deg": 95.0}, "sweep_deg"), ({"n_steps": 0}, "n_steps")])
def test_bad_tip_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TipSettings(**kwargs)


@pytest.mark.sim
def test_the_tip_plans_with_the_fingers_closed_through_its_poses(drake_models):
    from fvitgrasp.sim.planner import MotionPlanner

    scenario = Scenario("004_sugar_box", 0)
    planner = MotionPlanner(scenario)
    move = tip_move(_box_points((0.715, 0.765), (-0.09, 0.09), 0.09), BIN)
    home = np.asarray(scenario.iiwa_home, dtype=float)
    plan = planner.plan_through(move.poses, home, 1.0)
    assert plan.success, plan.reason
    assert list(plan.keyframes) == [f"p{i}" for i in range(len(move.poses))] + ["home"]
    for i, X in enumerate(move.poses):
        X_got = planner.X_WG(plan.keyframes[f"p{i}"])
        assert np.abs(X_got[:3, 3] - X[:3, 3]).max() < 0.0021  # the IK's position box, 2 mm a side
    np.testing.assert_allclose(plan.keyframes["home"], home)
    t = plan.times
    assert t["p0"] > 1.0 and all(a < b for a, b in zip(list(t.values())[:-1], list(t.values())[1:]))
    assert plan.t_end == pytest.approx(t["home"])
    w = lambda at: float(plan.wsg_traj.value(at)[0, 0])  # noqa: E731
    assert w(1.0) == pytest.approx(scenario.gripper.open_width)
    assert all(w(t[f"p{i}"]) == pytest.approx(0.0) for i in range(len(move.poses)))  # closed while it touches
    assert w(plan.t_end) == pytest.approx(scenario.gripper.open_width)  # open again at home


@pytest.mark.sim
@pytest.mark.slow
def test_a_bottle_against_a_wall_is_tipped_off_it_and_picked(drake_models):
    """Drop seed 4901 leaves the mustard bottle on its narrow side 14 mm from bin1's -x wall,
    its long side along it: every candidate collides with the bin (both methods failed:
    "no antipodal grasp on the cloud"). Tipped over away from the wall, it is picked."""
    import dataclasses

    from fvitgrasp.sim.episode import EpisodeOptions, EpisodeTools, run_episode

    scenario = Scenario("006_mustard_bottle", 4901)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution="whole-bin"))
    tools = EpisodeTools(scenario)
    before = run_episode(scenario, tools=tools, options=EpisodeOptions(tip=None))
    assert not before.success and before.reason.startswith("no antipodal grasp on the cloud"), before.reason
    assert before.n_tips == 0 and before.tips == []
    rec = run_episode(scenario, tools=tools)
    assert rec.success, rec.reason
    assert rec.n_tips == 1 and rec.tips[0]["planned"] and "-x wall" in rec.tips[0]["move"]
    assert rec.n_attempts == 1 and not rec.ungraspable
    assert 0 < rec.t_start_to_plan_s < rec.t_wall_s


@pytest.mark.sim
def test_a_re_pick_tips_first_only_an_object_too_long_to_close_on_along_its_wall(drake_models, monkeypatch):
    """After a pick that did not hold, a blocked object is tipped before the next pick only
    when it is longer along the wall than ``repick_along_wall`` and would not land wider
    than the gripper opens; a shorter one is closed on along the wall as it lies. With
    nothing feasible at all, any blocked object is tipped."""
    import dataclasses

    import fvitgrasp.sim.tipping as tipping
    from fvitgrasp.sim.episode import EpisodeOptions, EpisodeResult, EpisodeTools, _Episode
    from fvitgrasp.sim.planner import Plan

    scenario = Scenario("004_sugar_box", 0)
    ep = _Episode(scenario, EpisodeTools(scenario), EpisodeOptions(), EpisodeResult("004_sugar_box", 0, "geometric",
                                                                                     False, ""))
    planned = []
    monkeypatch.setattr(ep.tools.planner, "plan_through",
                        lambda *a, **k: planned.append(a) or Plan(False, "not planned here"))
    move = tip_move(_box_points((0.715, 0.765), (-0.09, 0.09), 0.09), BIN)
    limit = TipSettings().repick_along_wall
    cases = [(limit - 0.01, 0.09, True, False), (limit + 0.01, 0.09, True, True),
             (0.21, 0.16, True, False),  # it would land flat, wider than the gripper opens
             (limit - 0.01, 0.09, False, True), (0.21, 0.16, False, True)]
    for along, top, before_repick, plans in cases:
        this = dataclasses.replace(move, along_wall=along, top_height=top)
        monkeypatch.setattr(tipping, "tip_move", lambda *a, _m=this, **k: _m)
        n = len(planned)
        assert ep.tip(np.zeros((40, 3)), "bin1", 0.0, before_repick=before_repick) is False  # the stub never plans
        assert (len(planned) > n) == plans, (along, top, before_repick)
    assert [t["planned"] for t in ep.rec.tips] == [False, False, False] and ep.rec.n_tips == 0


def test_by_a_corner_the_press_moves_along_the_wall_until_the_palm_fits():
    """The palm (14.6 cm) lies along the blocking wall: pressed at the middle of a can lying
    along bin1's +y wall (y = 0.265) by the corner with its +x wall (x = 0.775), it would
    reach 8 mm into that wall; the press moves away from the corner, staying on the object."""
    from fvitgrasp.geometry.gripper import WSG_50

    s = TipSettings()
    half_palm = WSG_50.body_size[0] / 2
    corner = tip_move(_box_points((0.665, 0.765), (0.265 - 0.008 - 0.066, 0.265 - 0.008), 0.066), BIN, s)
    assert corner.wall == "bin1's +y wall"
    x_press = corner.poses[2][0, 3]
    assert x_press + half_palm <= 0.775 - s.palm_clearance + 1e-9  # the palm ends inside the +x wall
    assert 0.665 + s.inset - 1e-9 <= x_press < 0.715                 # on the can, off its middle (0.715)
    middle = tip_move(_box_points((0.53, 0.63), (0.265 - 0.008 - 0.066, 0.265 - 0.008), 0.066), BIN, s)
    assert middle.poses[2][0, 3] == pytest.approx(0.58, abs=1e-9)   # room for the palm: the middle
