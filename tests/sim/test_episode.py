"""One complete seeded episode, through the CLI: the object ends in the other bin."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.sim

OBJECT, SEED = "006_mustard_bottle", 3  # verified: picked from bin1, placed in bin2


def _grasps(X_WG: np.ndarray):
    """Candidates at the poses ``X_WG`` (K, 4, 4), every score and measure zero."""
    from fvitgrasp.geometry.antipodal import AntipodalGrasps

    K = len(X_WG)
    return AntipodalGrasps(X_WG=X_WG, **{f: np.zeros(K) for f in ("score", "antipodality", "top_down", "offcentre",
                                                                   "width", "n_contact", "seed_index", "roll",
                                                                   "depth")},
                           top_face=np.zeros(K, bool))


@pytest.mark.slow
def test_one_episode_moves_the_object_to_the_other_bin(drake_models, tmp_path):
    from fvitgrasp.cli.main import main

    out = tmp_path / "episode"
    assert main(["simulate", "--object", OBJECT, "--seed", str(SEED), "--out", str(out)]) == 0
    episodes = json.loads((out / "episodes.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert len(episodes) == 1
    rec = episodes[0]
    assert rec["object"] == OBJECT and rec["seed"] == SEED and rec["method"] == "geometric"
    assert rec["success"] is True, rec["reason"]
    assert (rec["source_bin"], rec["target_bin"]) == ("bin1", "bin2")
    assert summary["n_episodes"] == 1 and summary["success_rate"] == 1.0
    for key in ("t_perception_s", "t_render_s", "t_cloud_s", "t_grasp_search_s", "t_planning_s",
                "t_start_to_plan_s", "t_wall_s", "t_first_render_s", "t_station_warmup_s"):
        assert rec[key] > 0, key
    # the clock covers look, search and planning only, not the station's warm-up
    assert rec["t_start_to_plan_s"] < rec["t_wall_s"] - rec["t_station_warmup_s"] - rec["t_first_render_s"]
    assert rec["t_detector_s"] == 0 and rec["n_region_fallbacks"] == 0 and not rec["ungraspable"]
    assert rec["t_method_s"] == pytest.approx(rec["t_cloud_s"] + rec["t_grasp_search_s"])
    assert rec["n_points_processed"] > rec["n_cloud_points"] > 100
    assert len(rec["lift_turns_deg"]) == rec["n_attempts"] and rec["lift_turns_deg"][0] < 5  # one pick, held still
    assert summary["n_turned_picks"] == 0
    # the object's final position lies inside bin2's interior (bin2 centre at (0, -0.58))
    x, y, z = (row[3] for row in rec["X_WO_final"][:3])
    assert abs(x) < 0.195 and abs(y + 0.58) < 0.265 and 0.015 < z < 0.225
    for key in ("rgb", "depth", "cloud", "before", "during", "after", "meshcat_html"):
        assert (out / rec["pictures"][key]).stat().st_size > 1000, key
    html = (out / rec["pictures"]["meshcat_html"]).read_text()
    assert "<html" in html.lower() and "meshcat" in html.lower()


def test_unknown_object_on_the_command_line(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    assert main(["simulate", "--object", "banana", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "unknown object 'banana'" in err and "006_mustard_bottle" in err


@pytest.mark.slow
def test_a_flat_cracker_box_ends_quickly_as_ungraspable(drake_models):
    """Seed 0 drops the cracker box flat: both sides it shows are wider than the WSG opens."""
    from fvitgrasp.sim.episode import run_episode
    from fvitgrasp.sim.scenario import Scenario

    rec = run_episode(Scenario("003_cracker_box", 0))
    assert rec.ungraspable and not rec.success
    assert rec.reason.startswith("ungraspable:") and rec.object_extents["min_width_m"] > 0.115
    assert rec.t_planning_s == 0 and rec.n_grasp_candidates == 0 and rec.t_execution_wall_s == 0


@pytest.mark.slow
@pytest.mark.parametrize("obj, seed, before", [
    # a mustard bottle lying diagonally: the best-scored grasps closed across the diagonal,
    # the fingers came down on the (unseen) far corners of its collision box, and it shot
    # out of the gripper onto bin2's rim ("object ended outside both bins")
    ("006_mustard_bottle", 101, "diagonal squeeze"),
    # a gelatin box leaning on a wall: the only feasible grasps pinched its top edge with the
    # fingertips and slipped off three times ("object ended in bin1"). Now the pick holds,
    # though the box swings ~69 degrees in the pads to hang at the lift (lift_turns_deg)
    ("009_gelatin_box", 100, "pinch on the top edge"),
    # a standing mustard bottle taken from above at 30 degrees: the plan bent joint 6 to 2.0
    # rad, the station's plant pressed link 7 into link 5 (up to 470 N) from the pre-grasp on,
    # and the bottle turned out of the pads while carried, onto the floor between the bins
    ("006_mustard_bottle", 4504, "the arm pressed into itself"),
])
def test_grasps_that_slipped_now_hold(drake_models, obj, seed, before):
    import dataclasses

    import numpy as np

    from fvitgrasp.sim.episode import run_episode
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario(obj, seed)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution="whole-bin"))
    rec = run_episode(scenario)
    assert rec.success, f"{before}: {rec.reason}"
    assert rec.n_attempts == 1
    if obj == "009_gelatin_box":
        assert rec.lift_turns_deg[0] > 45  # turned to hang, and held: why turned picks are carried on
    x, y, _ = np.asarray(rec.X_WO_final)[:3, 3]
    assert abs(x) < 0.15 and abs(y + 0.58) < 0.2  # set down in the middle of bin2, away from the rims


class _FixedRect:
    """A predictor that always answers one rectangle (cx, cy, theta, w, h) in pixels."""

    def __init__(self, rect):
        from fvitgrasp.geometry.rects import GraspRects

        self.rects = GraspRects([rect])

    def predict(self, rgb):
        return self.rects


def _whole_bin_hybrid_episode(obj: str, seed: int, rect, search=None, options=None):
    import dataclasses

    from fvitgrasp.sim.episode import run_episode
    from fvitgrasp.sim.proposers import HybridProposer
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario(obj, seed)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution="whole-bin"))
    return run_episode(scenario, HybridProposer(_FixedRect(rect), search=search), options=options)


@pytest.mark.slow
def test_a_hybrid_re_pick_searches_the_whole_bin(drake_models, monkeypatch):
    """A gelatin box in a corner; the rectangle (the first shipped detector's) covers part of
    it, and every candidate of that region slipped: three picks from the same region ended
    "after 3 pick attempts: object ended in bin1". A re-pick now searches the whole bin.
    Since the region's search also keeps the gripper off the look's points of the rest of
    the box, the first pick holds; with that check blinded (and straight-down candidates
    ranked as before they paid twice the axis penalty) the region's pick slips again, and the
    re-pick must come from the whole bin."""
    import fvitgrasp.sim.grasping as grasping

    rect = [418.21, 323.3, -0.76, 60.83, 14.42]
    rec = _whole_bin_hybrid_episode("009_gelatin_box", 608, rect)
    assert rec.success and rec.n_attempts == 1, rec.reason
    monkeypatch.setattr(grasping, "gripper_hits_points", lambda X_WG, *a, **k: np.zeros(len(X_WG), bool))
    rec = _whole_bin_hybrid_episode("009_gelatin_box", 608, rect,
                                    search=grasping.GraspSearchSettings(top_face_axis_weight=1.0))
    assert rec.success, rec.reason
    assert rec.n_attempts == 2
    assert [p["fallback"] for p in rec.proposals] == ["", "re-pick after a grasp that did not hold"]
    assert rec.n_region_fallbacks == 1


def _lever_arm_about_the_mean(monkeypatch) -> None:
    """The lever-arm term's centre as it was before ``footprint_centre``: the points' mean.
    The scenes of the tests that use it were traced with it; the better centre ranks other
    candidates first there, and the case they reproduce no longer arises."""
    import fvitgrasp.sim.grasping as grasping

    monkeypatch.setattr(grasping, "footprint_centre", lambda p_W: np.asarray(p_W, dtype=float).mean(axis=0))


@pytest.mark.slow
def test_a_standing_box_is_lifted_clear_of_the_bin_by_the_hybrid(drake_models, monkeypatch):
    """A cracker box standing on end (21 cm tall); the rectangle is the one the first shipped
    detector gave on this scene. The lift height came from the searched cloud, for the
    hybrid the detected region only (the top face): the box's bottom, 20 cm lower, caught
    on bin1's wall and the box fell over ("pick attempt 2: ungraspable"). With the lever arm
    about the footprint's middle the region's three best candidates do not plan here and the
    whole bin's pick holds: the region's own pick is what this test needs, so the mean."""
    _lever_arm_about_the_mean(monkeypatch)
    rec = _whole_bin_hybrid_episode("003_cracker_box", 605, [257.87, 228.65, -0.36, 63.42, 12.58])
    assert rec.object_extents["height_m"] > 0.2  # standing on end, as dropped
    assert rec.success and rec.n_attempts == 1, rec.reason
    assert rec.n_region_fallbacks == 0


@pytest.mark.parametrize("narrow", [False, True])
def test_a_narrow_proposal_tries_fewer_candidates_before_it_widens(drake_models, monkeypatch, narrow):
    """The hybrid region's candidates lie close together: when the first few fail to plan
    (no arm pose beside a wall), the rest failed alike, each slowly. A proposal that asks for
    ``plan_tries`` (the hybrid's region, ``HybridSettings.plan_tries``) has that many tried,
    others ``max_plan_attempts``."""
    from fvitgrasp.sim.episode import EpisodeOptions, EpisodeResult, EpisodeTools, _Episode
    from fvitgrasp.sim.grasping import GraspSearchResult
    from fvitgrasp.sim.hybrid import HybridSettings
    from fvitgrasp.sim.planner import Plan
    from fvitgrasp.sim.proposers import Proposal
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario("004_sugar_box", 0)
    opts = EpisodeOptions()
    ep = _Episode(scenario, EpisodeTools(scenario), opts, EpisodeResult("004_sugar_box", 0, "hybrid", False, ""))
    tried = []
    monkeypatch.setattr(ep.tools.planner, "plan_pick_and_place",
                        lambda X, *a, **k: tried.append(X) or Plan(False, "stub: no plan"))
    K = 12
    X = np.tile(np.eye(4), (K, 1, 1))
    X[:, 0, 3] = 0.5 + 0.001 * np.arange(K)
    X[:, 2, 3] = 0.1
    found = GraspSearchResult(_grasps(X), np.ones(K, bool), np.full(K, 0.01))
    tries = HybridSettings().plan_tries
    proposal = Proposal(found, np.zeros((5, 3)), np.zeros((5, 3)), widen=(lambda *a, **k: None) if narrow else None,
                        plan_tries=tries if narrow else None)
    plan, reasons = ep.plan(proposal, "bin1", "bin2")
    assert plan is None and reasons == ["stub: no plan"] * len(tried)
    assert len(tried) == (tries if narrow else opts.max_plan_attempts)
    assert tries == 3 < opts.max_plan_attempts


@pytest.mark.slow
def test_a_bottle_out_of_reach_at_a_tilt_is_taken_straight_down(drake_models, monkeypatch):
    """A mustard bottle standing 6 cm past bin1's centre: the search's 8 best candidates all
    approach tilted by 30 or 60 degrees, and the arm reaches none of their pre-grasps
    ("no feasible motion plan ... the pregrasp pose is out of the arm's reach": the wrist
    beyond the straight arm, refused before any IK solve; for both methods). When nothing
    plans, the whole bin is searched again for straight-down approaches only, and one of
    those plans. (With the lever arm about the footprint's
    middle one of the first 8 plans already: the scene is reproduced with the mean.)"""
    import dataclasses

    _lever_arm_about_the_mean(monkeypatch)

    from fvitgrasp.sim.episode import EpisodeOptions, EpisodeTools, run_episode
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario("006_mustard_bottle", 5609)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution="whole-bin"))
    tools = EpisodeTools(scenario)
    before = run_episode(scenario, tools=tools, options=EpisodeOptions(straight_down_retry=False))
    assert not before.success and "the pregrasp pose is out of the arm's reach" in before.reason
    assert before.object_extents["height_m"] > 0.18 and before.n_straight_down == 0  # standing, as dropped
    rec = run_episode(scenario, tools=tools)
    assert rec.success and rec.n_attempts == 1, rec.reason
    assert rec.n_straight_down == 1 and rec.proposals[-1] == {"fallback": "", "search": "straight down"}
    assert rec.t_start_to_plan_s > 0 and rec.n_tips == 0


@pytest.mark.slow
def test_a_standing_cracker_box_keeps_its_top_face(drake_models, monkeypatch):
    """A cracker box standing on end reaches the bin's rim, its top face a few millimetres
    above it. Cropped at the rim, its cloud had the side faces only: the best candidates had
    no IK solution and the next, straight down, saw 13 mm of cloud between the pads; they
    closed on the box's top edge and knocked it flat ("pick attempt 2: ungraspable"). The
    crop now reaches 5 cm above the rim (``CloudSettings.above_rim``) and the box is picked.
    The drop ends at 1.5 s as when this was traced (``max_settle_time``): the box still
    rocked then, and settled on until calm it stands a little differently."""
    import dataclasses

    import fvitgrasp.sim.perception as perception
    from fvitgrasp.sim.episode import EpisodeTools, run_episode
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario("003_cracker_box", 5802)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(
        scenario.drop, distribution="whole-bin", max_settle_time=scenario.drop.settle_time))
    tools = EpisodeTools(scenario)
    rec = run_episode(scenario, tools=tools)
    assert rec.object_extents["height_m"] > 0.21 and not rec.ungraspable  # on end; its top seen
    assert rec.success and rec.n_attempts == 1, rec.reason
    interior = perception.bin_interior_box
    monkeypatch.setattr(perception, "bin_interior_box", lambda spec, wall, floor, above=0.0: interior(spec, wall, floor))
    before = run_episode(scenario, tools=tools)
    assert not before.success and "ungraspable" in before.reason and before.n_attempts == 2


@pytest.mark.slow
def test_a_bottle_on_its_side_is_lifted_clear_of_the_rim(drake_models):
    """A mustard bottle lying on its narrow side (9 cm tall) and the rectangle the shipped
    detector gave on it. The camera sees only its top half: the lowest point seen lies 4.7 cm
    above the floor. The lift height came from that point, 6 cm above the rim, so the bottle's
    lower half passed 1.3 cm above bin1's rim, caught it on the way across and fell between
    the bins ("object ended outside both bins"). The lift height now counts from the floor the
    object rests on; with the 1.3 cm the old rule left, it falls again."""
    from fvitgrasp.sim.episode import EpisodeOptions

    rect = [400.17, 292.68, 0.22, 53.63, 13.13]
    rec = _whole_bin_hybrid_episode("006_mustard_bottle", 5100, rect)
    assert rec.success and rec.n_attempts == 1, rec.reason
    assert rec.lift_turns_deg[0] > 40  # it swings ~50 degrees in the pads at the lift, and still holds
    assert rec.object_extents["height_m"] < 0.1  # on its side, as dropped
    rec = _whole_bin_hybrid_episode("006_mustard_bottle", 5100, rect, options=EpisodeOptions(lift_clearance=0.013))
    assert not rec.success and "outside both bins" in rec.reason


def test_turn_angles_and_turned_picks():
    from fvitgrasp.sim.episode import TURNED_DEG, rotation_angle_deg, turned_picks

    X, Y = np.eye(4), np.eye(4)
    Y[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # a quarter turn about x
    assert rotation_angle_deg(X, Y) == pytest.approx(90.0) and rotation_angle_deg(Y, Y) == pytest.approx(0.0, abs=1e-6)
    assert turned_picks([0.3, TURNED_DEG + 0.1, None, 95.0, TURNED_DEG]) == 2


def test_the_method_part_inside_start_to_plan_stops_with_its_clock():
    """``t_method_to_plan_s`` is the method's time of the proposals made before the first
    completed plan, the part of start-to-plan the method changes; a re-pick's proposal after
    it counts into ``t_method_s`` (every pick) only, and the clock stops once."""
    import time

    from fvitgrasp.sim.episode import EpisodeResult
    from fvitgrasp.sim.grasping import GraspSearchResult
    from fvitgrasp.sim.proposers import Proposal

    def proposal(t):
        found = GraspSearchResult(_grasps(np.zeros((0, 4, 4))), np.zeros(0, bool), np.zeros(0))
        return Proposal(found, np.zeros((0, 3)), np.zeros((0, 3)), t_cloud_s=t, t_detector_s=t, t_search_s=t)

    rec = EpisodeResult("004_sugar_box", 0, "hybrid", False, "")
    rec.add_proposal(proposal(0.01))  # the region
    rec.add_proposal(proposal(0.02))  # its widening, before anything planned
    t_start = time.perf_counter() - 0.5
    rec.clock_first_plan(t_start)
    first = rec.t_start_to_plan_s
    rec.add_proposal(proposal(0.1))   # a re-pick after the grasp did not hold
    rec.clock_first_plan(t_start - 10.0)
    assert rec.t_method_to_plan_s == pytest.approx(0.09)
    assert rec.t_method_s == pytest.approx(0.39)
    assert rec.t_start_to_plan_s == first >= 0.5

