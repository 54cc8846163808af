"""One bin-picking episode, end to end, and a result record of it.

The task state machine of the paper: look into the first bin; if it holds the object, pick it
and place it in the second bin, otherwise look into the second and move the object to the
first. One episode:

1. the object is dropped (seeded) into the first bin and settles (:func:`settle_object`);
2. the station simulation starts with the robot at home; the source bin's camera renders RGB-D
   and the object's cloud is built (perception);
3. antipodal grasps are sampled and checked against the bins (grasp search);
4. keyframe IK + trajectory for the best candidate that plans (motion planning; the next
   candidate is tried when one fails);
5. the iiwa and WSG follow the plan in simulation; then the source bin's camera looks again:
   when it still sees the object (it slipped out of the gripper) the arm returns home and
   steps 3-5 repeat on that new view, up to ``max_pick_attempts`` picks. An object that lies
   against a bin wall with no room for a finger beside it (nothing feasible, or before a
   re-pick of one too long to close on along the wall) is first tipped away from the wall
   (:mod:`fvitgrasp.sim.tipping`; not a pick) and looked at again. Success (judged from
   the simulator's state, never used for control) is the object *resting inside the target
   bin* at the end.

Wall times of steps 2-4 are measured as the paper does and summed over the pick attempts;
``t_start_to_plan_s`` runs from the start of the pick (station ready: renderer warm, the
first ``warmup_time`` of simulated time done) to the first completed plan. Failures end the episode with a reason in the record; they do not raise.
"""

from __future__ import annotations

import functools
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fvitgrasp.atomic import write_bytes_atomic, write_figure_atomic
from fvitgrasp.sim.scenario import Scenario
from fvitgrasp.sim.tipping import TipSettings

METHODS = ("geometric", "hybrid")


@dataclass
class EpisodeResult:
    """The record of one episode (one row of ``episodes.json``).

    Wall times (s), summed over the pick attempts: ``t_render_s`` (the cameras' RGB-D),
    ``t_cloud_s`` (lifting depth into the cloud the search uses: the whole bin, or the
    detected region), ``t_perception_s`` (render + look + cloud: images to cloud),
    ``t_detector_s`` (the detector's inference; 0 for geometry), ``t_grasp_search_s``
    (antipodal sampling, scoring, Drake-side checks), ``t_method_s`` (cloud + detector +
    search: the part the method changes), ``t_planning_s``; ``t_start_to_plan_s`` from the
    start of the station simulation to the first completed plan (the paper's measure), and
    ``t_method_to_plan_s`` the part of it the method changes (``t_method_s`` of the proposals
    made before that plan: re-picks after a grasp that did not hold come later);
    ``t_first_render_s`` the cold first render of a fresh station, paid before the clock
    starts when the renderer is warmed up (``EpisodeOptions.warm_renderer``);
    ``t_station_warmup_s`` the wall time of the station's first ``warmup_time`` of simulated
    time (controllers take hold, contacts settle), also before the clock.
    """

    object: str
    seed: int
    method: str
    success: bool
    reason: str
    ungraspable: bool = False
    t_render_s: float = 0.0
    t_cloud_s: float = 0.0
    t_perception_s: float = 0.0
    t_detector_s: float = 0.0
    t_grasp_search_s: float = 0.0
    t_method_s: float = 0.0
    t_planning_s: float = 0.0
    t_start_to_plan_s: float = 0.0
    t_method_to_plan_s: float = 0.0
    t_first_render_s: float = 0.0
    t_station_warmup_s: float = 0.0
    t_wall_s: float = 0.0
    sim_time_s: float = 0.0
    t_execution_wall_s: float = 0.0
    t_settle_wall_s: float = 0.0
    source_bin: str = ""
    target_bin: str = ""
    n_cloud_points: int = 0
    n_points_processed: int = 0          # depth pixels lifted into the world for the search
    n_grasp_candidates: int = 0
    n_feasible_grasps: int = 0
    grasp_rank: int = -1
    n_attempts: int = 0
    n_ik_solves: int = 0
    grasp_score: float = float("nan")
    n_region_fallbacks: int = 0          # hybrid: detected regions that gave nothing -> whole bin
    n_tips: int = 0                      # objects tipped away from a wall that blocked every grasp
    tips: list = field(default_factory=list)  # each tip tried: what it did, whether it planned
    n_straight_down: int = 0             # searches again for straight-down approaches only, after
                                         # no candidate planned (see proposers.straight_down)
    lift_turns_deg: list = field(default_factory=list)  # per executed pick, how far the object
                                         # turned in the pads between the end of the squeeze and the
                                         # end of the lift (the simulator's truth: a diagnostic)
    object_extents: dict = field(default_factory=dict)
    proposals: list = field(default_factory=list)
    X_WO_final: list = field(default_factory=list)
    pictures: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not np.isfinite(v):
                d[k] = None
        return d

    def add_proposal(self, proposal) -> None:
        """Count one proposer call into the record."""
        self.t_cloud_s += proposal.t_cloud_s
        self.t_detector_s += proposal.t_detector_s
        self.t_grasp_search_s += proposal.t_search_s
        self.t_method_s += proposal.t_method_s
        self.n_points_processed += proposal.n_points_processed
        self.n_cloud_points = int(len(proposal.p_W))
        self.n_grasp_candidates = len(proposal.found.grasps)
        self.n_feasible_grasps = int(proposal.found.feasible.sum())
        if proposal.fallback:
            self.n_region_fallbacks += 1
        self.proposals.append({"fallback": proposal.fallback, **proposal.info})

    def clock_first_plan(self, t_start: float) -> None:
        """Stop the paper's clock (start to the first completed plan, or to the decision that
        there is none) unless it has stopped already, and keep the method's part of it."""
        if not self.t_start_to_plan_s:
            self.t_start_to_plan_s = time.perf_counter() - t_start
            self.t_method_to_plan_s = self.t_method_s


@dataclass
class EpisodeOptions:
    """What to record: pictures (PNG) and a Meshcat replay (HTML) into ``out_dir``; how hard
    to try.

    ``warm_renderer``: render once before the clock starts (a station that runs many picks
    has a warm renderer); the cold render's time is recorded apart (``t_first_render_s``).
    ``warmup_time`` (s of simulated time) runs before the clock too (``t_station_warmup_s``).
    """

    out_dir: Path | None = None
    pictures: bool = False
    meshcat_html: bool = False
    warmup_time: float = 0.2
    warm_renderer: bool = True
    max_plan_attempts: int = 8           # grasp candidates tried by the planner per pick (a proposal
                                         # may ask for fewer, ``Proposal.plan_tries``: the hybrid's
                                         # region, which has the whole bin to fall back on)
    max_pick_attempts: int = 3           # picks tried while the object is still in the source bin
    min_object_points: int = 30          # of the look's sparse points (every 2nd pixel)
    resting_speed: float = 0.05          # m/s: below this the object counts as resting (a can
                                         # may keep rolling slowly on a frictionless-rolling floor)
    max_extra_settle_time: float = 3.0   # s of extra simulation to let it come to rest
    tip: TipSettings | None = field(default_factory=TipSettings)  # None: never tip an object off a wall
    straight_down_retry: bool = True     # no candidate planned: search again, straight down only
    lift_clearance: float = 0.06         # m above the bins' rims that the object's lowest possible
                                         # point (the floor it rests on) is lifted to before it is carried


class EpisodeTools:
    """Heavy objects that depend only on the layout, built once and shared by many episodes:
    the motion planner's collision scene and the gripper collision checker."""

    def __init__(self, scenario: Scenario):
        from fvitgrasp.sim.grasping import GripperCollisionChecker
        from fvitgrasp.sim.planner import MotionPlanner

        self.planner = MotionPlanner(scenario)
        self.checker = GripperCollisionChecker(scenario)


def object_in_bin(scenario: Scenario, bin_name: str, X_WO: np.ndarray, margin: float = 0.0) -> bool:
    """Whether the object's origin lies inside the bin's interior (below its rim)."""
    spec = scenario.bin(bin_name)
    p_B = np.linalg.inv(spec.X_WB()) @ np.append(X_WO[:3, 3], 1.0)
    hx, hy, hz = np.asarray(spec.inner_size) / 2
    return bool(abs(p_B[0]) < hx - margin and abs(p_B[1]) < hy - margin
                and spec.floor_height < p_B[2] < spec.floor_height + 2 * hz)


_BLAS_LIMITED = []


def limit_blas_threads() -> None:
    """Keep numpy's BLAS to one thread in a process that runs episodes (once per process).

    The episode's numpy work is small (normals, a few matrix products), and OpenBLAS's idle
    threads keep spinning after it: on this project's 2-core machine they made the
    detector's next inference 2-4x slower (60-130 ms instead of ~30 ms after a second of
    numpy work, measured with torch's own threads). One BLAS thread costs the numpy side
    nothing measurable here."""
    if _BLAS_LIMITED:
        return
    from threadpoolctl import threadpool_limits

    _BLAS_LIMITED.append(threadpool_limits(1, user_api="blas"))


def _quiet_drake() -> None:
    logging.getLogger("drake").setLevel(logging.ERROR)


class _Episode:
    """One episode's station simulation and the steps of the state machine."""

    def __init__(self, scenario: Scenario, tools: EpisodeTools, opts: EpisodeOptions, rec: EpisodeResult):
        from pydrake.systems.analysis import Simulator

        from fvitgrasp.sim.station import build_station, settle_object

        self.scenario, self.tools, self.opts, self.rec = scenario, tools, opts, rec
        t0 = time.perf_counter()
        X_WO = settle_object(scenario)
        rec.t_settle_wall_s = time.perf_counter() - t0
        self.meshcat = None
        if opts.meshcat_html:
            from pydrake.geometry import Meshcat

            self.meshcat = Meshcat()
        self.station = build_station(scenario, X_WO, meshcat=self.meshcat, include_picture=opts.pictures)
        self.sim = Simulator(self.station.diagram)
        self.ctx = self.sim.get_mutable_context()
        if self.meshcat is not None:
            self.meshcat.StartRecording(set_visualizations_while_recording=False)
        self.plant = self.station.plant
        self.plant_ctx = self.plant.GetMyContextFromRoot(self.ctx)
        self.data: dict = {}  # what the pictures are drawn from
        self.object_centre_W = None  # of the latest look
        self.failed_X_WG: list[np.ndarray] = []  # grasps executed that did not hold
        self.pictures: dict[str, str] = {}

    # -- looking --------------------------------------------------------------------------
    def look(self, bin_name: str):
        """Render ``bin_name``'s camera and find the object's sparse points in it."""
        from fvitgrasp.sim import perception

        t0 = time.perf_counter()
        view = perception.look(self.station, self.ctx, bin_name)
        t1 = time.perf_counter()
        points = perception.object_points(view)
        view.object_points_W = points
        t2 = time.perf_counter()
        self.rec.t_render_s += t1 - t0
        self.rec.t_perception_s += t2 - t0
        # where the object is set down from: the middle of what the camera sees of it
        self.object_centre_W = (points.min(axis=0) + points.max(axis=0)) / 2 if len(points) else None
        return view, points

    def picture(self, key: str) -> None:
        from fvitgrasp.sim import perception

        if self.opts.pictures:
            self.data[key] = perception.render(self.station, self.ctx, self.scenario.picture_camera.name)[0]

    def object_pose(self) -> np.ndarray:
        return self.plant.EvalBodyPoseInWorld(self.plant_ctx, self.station.handles.object_body).GetAsMatrix4()

    def resting(self) -> bool:
        v = self.plant.EvalBodySpatialVelocityInWorld(self.plant_ctx, self.station.handles.object_body)
        return bool(np.linalg.norm(v.translational()) < self.opts.resting_speed)

    # -- proposing, planning and moving ---------------------------------------------------
    def propose(self, proposer, view, rng):
        """Ask ``proposer`` (an object with ``propose`` or a widening callable) for
        candidates on ``view`` and count the call into the record."""
        call = proposer.propose if hasattr(proposer, "propose") else proposer
        proposal = call(view, self.scenario, rng, self.tools.checker)
        self.rec.add_proposal(proposal)
        self.rec.t_perception_s += proposal.t_cloud_s
        self.data.update(view=view, proposal=proposal)
        return proposal

    def plan_timed(self, proposal, source: str, target: str):
        """:meth:`plan`, its wall time added to the record's planning time."""
        t0 = time.perf_counter()
        plan, reasons = self.plan(proposal, source, target)
        self.rec.t_planning_s += time.perf_counter() - t0
        return plan, reasons

    def plan(self, proposal, source: str, target: str):
        """The first of the best candidates that plans, or (None, reasons).

        Candidates refused only because a keyframe away from the object bends the wrist into
        itself are tried again, if none plans, with those keyframes free to turn the gripper
        (``plan_pick_and_place(turn=True)``): a last resort, as turning while the object
        still touches the bin can pry it out of the pads."""
        rec, found = self.rec, proposal.found
        object_centre_W = self.object_centre_W
        rim = max(b.rim_z_W() for b in self.scenario.bins)
        floor_z = self.scenario.bin(source).floor_z_W()
        q_now = self.plant.GetPositions(self.plant_ctx, self.station.handles.iiwa)
        reasons = []
        # a re-pick does not repeat a grasp that already failed to hold (unless nothing else is left)
        order = [r for r in found.order if not repeats_a_failure(found.grasps.X_WG[r], self.failed_X_WG)] \
            or list(found.order)
        bent = []
        tries = min(self.opts.max_plan_attempts, proposal.plan_tries or self.opts.max_plan_attempts)
        for turn, ranks in ((False, order[:tries]), (True, bent)):
            for rank in ranks:
                X_WG = found.grasps.X_WG[rank]
                # how far the object reaches below G: to the floor it rests on. Not to the lowest
                # point seen: the searched cloud is, for the hybrid, the detected region only (a
                # standing box's top face: its bottom, 20 cm lower, dragged over the bin wall), and
                # one camera sees only the top half of a bottle on its side (the lowest seen
                # point 4.7 cm above the floor: carried across, it caught the rim and fell)
                hang = X_WG[2, 3] - floor_z
                lift_z = max(rim + hang + self.opts.lift_clearance, X_WG[2, 3] + 0.1)
                candidate = self.tools.planner.plan_pick_and_place(X_WG, q_now, self.ctx.get_time(), source,
                                                                   target, lift_z, object_centre_W, turn=turn)
                rec.n_ik_solves += candidate.n_ik_solves
                if candidate.success:
                    rec.grasp_rank, rec.grasp_score = int(rank), float(found.grasps.score[rank])
                    return candidate, reasons
                reasons.append(candidate.reason)
                if not turn and candidate.bent_at:
                    bent.append(rank)
        return None, reasons

    def execute(self, plan, picture: tuple[str, str] = ("during", "lift")) -> None:
        """Follow ``plan`` to its end and let things settle; with pictures on, the picture
        camera's frame ``picture[0]`` is taken on arrival at keyframe ``picture[1]``.

        How far the object turned in the pads between the end of the squeeze and the end of
        the lift is recorded (``lift_turns_deg``). It is read from the simulator's true poses,
        so it is a diagnostic for the record and never steers the robot."""
        t0 = time.perf_counter()
        self.station.iiwa_source.UpdateTrajectory(plan.q_traj)
        self.station.wsg_source.UpdateTrajectory(plan.wsg_traj)
        key, keyframe = picture
        if {"grasp", "lift"} <= set(plan.times):
            tm = self.scenario.timings
            self.sim.AdvanceTo(plan.times["grasp"] + tm.close_time + tm.squeeze_time)
            X_GO_squeezed = self.object_in_gripper()
            self.sim.AdvanceTo(plan.times["lift"])
            self.rec.lift_turns_deg.append(round(rotation_angle_deg(X_GO_squeezed, self.object_in_gripper()), 1))
        if self.opts.pictures and keyframe in plan.times:
            if self.ctx.get_time() < plan.times[keyframe]:
                self.sim.AdvanceTo(plan.times[keyframe])
            self.picture(key)
        self.sim.AdvanceTo(plan.t_end + self.scenario.timings.final_settle_time)
        self.rec.t_execution_wall_s += time.perf_counter() - t0

    def object_in_gripper(self) -> np.ndarray:
        """X_GO: the object's true pose in the gripper body's frame, now (diagnostics only)."""
        wsg = self.plant.GetBodyByName("body", self.station.handles.wsg)
        return np.linalg.inv(self.plant.EvalBodyPoseInWorld(self.plant_ctx, wsg).GetAsMatrix4()) @ self.object_pose()

    def clock_first_plan(self, t_start: float) -> None:
        """Stop the paper's clock (:meth:`EpisodeResult.clock_first_plan`)."""
        self.rec.clock_first_plan(t_start)

    def tip(self, points, source: str, t_start: float, before_repick: bool = False) -> bool:
        """Tip the object away from a bin wall that leaves no room for a finger beside it
        (:mod:`fvitgrasp.sim.tipping`), then wait for it to settle; False (nothing moved) when
        no wall blocks it, this episode's tips are used up, or the move does not plan.
        ``before_repick``: only an object also too long to be closed on along the wall
        (``TipSettings.repick_along_wall``): a grasp on it already failed to hold, and the
        ones the search finds beside such a wall pinch edges; and only one that would not land
        wider than the gripper opens (:meth:`~fvitgrasp.sim.tipping.TipMove.lands_within`),
        and then only a wall without room for a finger blocks (the rule measured before
        re-picks; a wall without room for the palm blocks only when nothing else is left).
        The scene is a new one after a tip: the grasps that failed before are forgotten."""
        from fvitgrasp.geometry.gripper import WSG_50
        from fvitgrasp.sim.tipping import tip_move

        s, rec = self.opts.tip, self.rec
        if s is None or rec.n_tips >= len(s.press_depths):
            return False
        move = tip_move(points, self.scenario.bin(source), s, press=s.press_depths[rec.n_tips],
                        palm_blocks=not before_repick)
        if move is None or (before_repick and (move.along_wall <= s.repick_along_wall
                                               or not move.lands_within(WSG_50.pad_gap()))):
            return False
        t0 = time.perf_counter()
        q_now = self.plant.GetPositions(self.plant_ctx, self.station.handles.iiwa)
        plan = self.tools.planner.plan_through(move.poses, q_now, self.ctx.get_time())
        rec.t_planning_s += time.perf_counter() - t0
        rec.n_ik_solves += plan.n_ik_solves
        self.clock_first_plan(t_start)
        rec.tips.append({"move": move.describe(), "planned": plan.success, "reason": plan.reason})
        if not plan.success:
            return False
        rec.n_tips += 1
        self.failed_X_WG.clear()
        self.execute(plan, picture=("tip", f"p{2 + s.n_steps // 2}"))  # halfway through the sweep
        return True

    def return_home(self, previous_plan) -> None:
        """After a failed pick: back home (via above the target bin), gripper open."""
        planner = self.tools.planner
        home = np.asarray(self.scenario.iiwa_home, dtype=float)
        q_now = self.plant.GetPositions(self.plant_ctx, self.station.handles.iiwa)
        traj, t_home = planner.joint_path([q_now, previous_plan.keyframes["preplace"], home], self.ctx.get_time())
        self.station.iiwa_source.UpdateTrajectory(traj)
        self.station.wsg_source.UpdateTrajectory(planner.hold_open(self.ctx.get_time(), t_home))
        self.sim.AdvanceTo(t_home + 0.3)

    # -- the end ----------------------------------------------------------------------------
    def finish(self, reason: str, t_episode: float) -> EpisodeResult:
        rec, opts, ctx = self.rec, self.opts, self.ctx
        if not reason:
            resting = self.resting()
            t_limit = ctx.get_time() + opts.max_extra_settle_time
            while not resting and ctx.get_time() < t_limit - 1e-9:  # e.g. a can still rolling
                self.sim.AdvanceTo(min(ctx.get_time() + 0.25, t_limit))
                resting = self.resting()
            X_final = self.object_pose()
            inside = object_in_bin(self.scenario, rec.target_bin, X_final)
            rec.success = bool(inside and resting)
            if not inside:
                where = next((b.name for b in self.scenario.bins if object_in_bin(self.scenario, b.name, X_final)),
                             None)
                reason = (f"object ended in {where}, not in {rec.target_bin}" if where
                          else f"object ended outside both bins at {np.round(X_final[:3, 3], 3).tolist()}")
            elif not resting:
                reason = "object still moving at the end"
            if reason and rec.n_attempts > 1:
                reason = f"after {rec.n_attempts} pick attempts: {reason}"
        rec.reason = reason
        rec.sim_time_s = float(ctx.get_time())
        rec.X_WO_final = np.round(self.object_pose(), 5).tolist()
        if self.meshcat is not None:
            self.meshcat.StopRecording()
            self.meshcat.PublishRecording()
            if opts.out_dir is not None:
                path = Path(opts.out_dir) / f"{self.scenario.object}_seed{self.scenario.seed}_meshcat.html"
                write_bytes_atomic(path, self.meshcat.StaticHtml())
                self.pictures["meshcat_html"] = path.name
        if opts.pictures and opts.out_dir is not None:
            self.pictures.update(_save_pictures(opts.out_dir, self.scenario, self.data))
        rec.pictures = dict(self.pictures)
        rec.t_wall_s = time.perf_counter() - t_episode
        return rec


def run_episode(scenario: Scenario, proposer=None, *, tools: EpisodeTools | None = None,
                options: EpisodeOptions | None = None) -> EpisodeResult:
    """Run one episode of ``scenario`` and return its record (never raises for a failed pick).

    ``proposer`` (:mod:`fvitgrasp.sim.proposers`; default the geometric one) is the only
    part that differs between methods: it turns a bin's rendered view into grasp candidates.
    The state machine: look into the first bin (the second if the first is empty); end as
    ``ungraspable`` when no two-finger grasp can exist in the object's resting pose; propose;
    plan; execute; look again, and pick again while the object is still in the source bin
    (skipping grasps that failed; with the proposal's wider search, ``Proposal.widen``,
    when it has one: the hybrid's region is not trusted twice); tip an object off a wall
    that leaves no room for a finger (:meth:`_Episode.tip`) and look again.
    """
    from fvitgrasp.geometry.graspability import assess_graspability
    from fvitgrasp.geometry.gripper import WSG_50
    from fvitgrasp.sim.proposers import GeometricProposer, straight_down

    proposer = proposer or GeometricProposer()
    _quiet_drake()
    opts = options or EpisodeOptions()
    t_episode = time.perf_counter()
    rec = EpisodeResult(scenario.object, scenario.seed, proposer.name, False, "")
    ep = _Episode(scenario, tools or EpisodeTools(scenario), opts, rec)
    rng = np.random.default_rng([scenario.seed, 1])
    source, target = scenario.bins[0].name, scenario.bins[1].name
    if opts.warm_renderer:
        from fvitgrasp.sim import perception

        t0 = time.perf_counter()
        perception.look(ep.station, ep.ctx, source)
        rec.t_first_render_s = time.perf_counter() - t0

    # Outside the clock, as for a station that runs many picks: the first ``warmup_time`` of
    # simulated time (the controllers take hold, contacts settle) and the picture camera,
    # which is for people, not for the method.
    t0 = time.perf_counter()
    ep.sim.AdvanceTo(opts.warmup_time)
    rec.t_station_warmup_s = time.perf_counter() - t0
    ep.picture("before")
    t_start = time.perf_counter()  # the station is ready and the pick starts: the paper's clock
    view, points = ep.look(source)
    if len(points) < opts.min_object_points:  # first bin empty: look into the second one
        view, points = ep.look(target)
        source, target = target, source
    rec.source_bin, rec.target_bin = source, target
    previous_plan = None
    widen = None  # set after a pick: how a re-pick searches wider (None: ask the proposer again)
    attempt = 0
    while attempt < opts.max_pick_attempts:
        attempt += 1
        rec.n_attempts = attempt
        if len(points) < opts.min_object_points:
            where = "either bin" if attempt == 1 else source
            return ep.finish(_attempt_reason(attempt, f"no object seen in {where} ({len(points)} points)"), t_episode)
        verdict = assess_graspability(points, WSG_50.pad_gap(), scenario.bin(source).floor_z_W())
        rec.object_extents = {"min_width_m": round(verdict.min_width, 4), "max_width_m": round(verdict.max_width, 4),
                              "height_m": round(verdict.height, 4)}
        if not verdict.graspable:
            # only the scene as dropped counts as ungraspable: an object a failed pick knocked
            # into such a pose is that pick's failure, not the scene's
            rec.ungraspable = attempt == 1 and not rec.n_tips
            ep.clock_first_plan(t_start)
            return ep.finish(_attempt_reason(attempt, verdict.reason), t_episode)

        if widen is not None:
            # a re-pick after a grasp that did not hold: the narrower search it came from
            # (the hybrid's detected region) is not trusted twice; the whole bin instead
            proposal = ep.propose(functools.partial(widen, reason="re-pick after a grasp that did not hold"),
                                  view, rng)
        else:
            proposal = ep.propose(proposer, view, rng)
        region_widen = proposal.widen
        if not proposal.found.feasible.any():
            if ep.tip(points, source, t_start):  # a wall left no room for a finger: a new scene
                view, points = ep.look(source)
                widen = None
                attempt -= 1  # a tip is not a pick
                continue
            ep.clock_first_plan(t_start)
            return ep.finish(_attempt_reason(attempt, proposal.found.reason), t_episode)

        plan, reasons = ep.plan_timed(proposal, source, target)
        if plan is None and proposal.widen is not None:
            # e.g. the hybrid's region gave candidates, none of which plans: the whole bin
            proposal = ep.propose(proposal.widen, view, rng)
            if proposal.found.feasible.any():
                plan, more = ep.plan_timed(proposal, source, target)
                reasons += more
        if plan is None and opts.straight_down_retry:
            # the arm reaches a straight-down approach where tilted ones are out of reach
            retry = ep.propose(straight_down, view, rng)
            rec.n_straight_down += 1
            if retry.found.feasible.any():
                plan, more = ep.plan_timed(retry, source, target)
                reasons += more
                proposal = retry if plan is not None else proposal
        if plan is None and ep.tip(points, source, t_start):
            view, points = ep.look(source)
            widen = None
            attempt -= 1
            continue
        ep.clock_first_plan(t_start)
        if plan is None:
            common = max(set(reasons), key=reasons.count) if reasons else proposal.found.reason
            return ep.finish(_attempt_reason(
                attempt, f"no feasible motion plan for {len(reasons)} grasp candidates (most often: {common})"),
                t_episode)
        ep.data.update(plan=plan, X_WG=proposal.found.grasps.X_WG[rec.grasp_rank])
        widen = widen or region_widen

        ep.execute(plan)
        previous_plan = plan
        # look again with the source bin's camera (the arm is over the target bin now): an
        # object still seen there slipped out of the gripper and is picked again
        view, points = ep.look(source)
        if len(points) < opts.min_object_points:
            break  # placed (finish() checks it rests in the target) or lost elsewhere
        ep.failed_X_WG.append(plan.poses["grasp"])  # still in the source bin: try elsewhere next
        if attempt < opts.max_pick_attempts:
            ep.return_home(previous_plan)
            view, points = ep.look(source)
            if ep.tip(points, source, t_start, before_repick=True):
                view, points = ep.look(source)
                widen = None
    ep.picture("after")
    return ep.finish("", t_episode)


#: a pick whose object turned more than this (degrees) in the pads at the lift counts as turned
TURNED_DEG = 20.0


def turned_picks(lift_turns_deg: list) -> int:
    """How many of a record's picks turned more than :data:`TURNED_DEG` in the pads."""
    return sum(1 for a in lift_turns_deg if a is not None and a > TURNED_DEG)


def rotation_angle_deg(X_A: np.ndarray, X_B: np.ndarray) -> float:
    """The angle (degrees) of the rotation that takes pose ``X_A``'s orientation to ``X_B``'s."""
    R = np.asarray(X_A)[:3, :3].T @ np.asarray(X_B)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def repeats_a_failure(X_WG: np.ndarray, failed: list, distance: float = 0.02, angle_deg: float = 30.0) -> bool:
    """Whether ``X_WG`` is (nearly) one of the ``failed`` grasps (executed, did not hold):
    its origin within ``distance`` (m) and its closing axis within ``angle_deg`` of one of
    them, either sign (the gripper is symmetric)."""
    for X in failed:
        close = np.linalg.norm(np.asarray(X)[:3, 3] - X_WG[:3, 3]) < distance
        if close and abs(float(np.asarray(X)[:3, 0] @ X_WG[:3, 0])) > np.cos(np.deg2rad(angle_deg)):
            return True
    return False


def _attempt_reason(attempt: int, reason: str) -> str:
    return reason if attempt == 1 else f"pick attempt {attempt}: {reason}"


# ------------------------------------------------------------------------------ pictures

def _save_png(path: Path, image: np.ndarray) -> None:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    write_bytes_atomic(path, buf.getvalue())


def _save_fig(path: Path, fig) -> None:
    write_figure_atomic(path, fig, bbox_inches="tight")


def _save_pictures(out_dir, scenario: Scenario, data: dict) -> dict:
    """Write camera RGB/depth, the cloud with the chosen grasp and the picture-camera frames;
    for a detector's proposal also the image with the predicted region and the region's
    cloud beside the whole bin's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    stem = f"{scenario.object}_seed{scenario.seed}"
    names: dict[str, str] = {}
    view, proposal = data.get("view"), data.get("proposal")
    if view is not None:
        _save_png(out / f"{stem}_rgb.png", view.rgb)
        names["rgb"] = f"{stem}_rgb.png"
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        d = np.where(np.isfinite(view.depth) & (view.depth > 0), view.depth, np.nan)
        im = ax.imshow(d, cmap="viridis")
        fig.colorbar(im, ax=ax, label="depth (m)")
        ax.set_title(f"{view.camera_name} depth")
        ax.axis("off")
        _save_fig(out / f"{stem}_depth.png", fig)
        plt.close(fig)
        names["depth"] = f"{stem}_depth.png"
    if proposal is not None and len(proposal.p_W):
        names["cloud"] = _plot_cloud(out / f"{stem}_cloud_grasp.png", proposal.p_W, data.get("X_WG"),
                                     proposal.found)
        if view is not None and proposal.info.get("region_corners"):
            names["region"] = _plot_region(out / f"{stem}_region.png", view, proposal)
    for key in ("before", "tip", "during", "after"):
        if key in data:
            _save_png(out / f"{stem}_{key}.png", data[key])
            names[key] = f"{stem}_{key}.png"
    return names


def _plot_region(path: Path, view, proposal) -> str:
    """Three panels: the camera image with the predicted rectangle, its grown region and the
    zoom stage's crop centre; the region's pixel mask; the region's cloud (searched) over the
    whole bin's (not built)."""
    import matplotlib.pyplot as plt

    from fvitgrasp.geometry.rects import GraspRects
    from fvitgrasp.sim.perception import polygon_pixels, view_cloud

    H, W = view.depth.shape[:2]
    corners = np.asarray(proposal.info["region_corners"], dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    axes[0].imshow(view.rgb)
    if proposal.info.get("rect") is not None:
        rect = GraspRects(np.asarray([proposal.info["rect"]])).corners()[0]
        axes[0].fill(*rect.T, fill=False, ec="red", lw=1.5, label="predicted grasp")
    if proposal.info.get("zoom_centre") is not None:
        axes[0].plot(*proposal.info["zoom_centre"], "+", c="magenta", ms=12, mew=2,
                     label="object's visible centre (zoom crop)")
    for poly in corners:
        axes[0].fill(*poly.T, fill=False, ec="yellow", lw=1.2, ls="--", label="region (grown)")
    # the pixels lifted: the grown rectangle, or the image of the world column under it
    polygons = [np.asarray(p, dtype=float) for p in proposal.info.get("region_polygons", corners)]
    if proposal.info.get("region_polygons"):
        for poly in polygons:
            axes[0].fill(*poly.T, fill=False, ec="cyan", lw=1.0, label="column to the floor (lifted)")
    axes[0].legend(loc="lower right", fontsize=8)
    axes[0].set_title("detector on the camera image")
    mask = np.zeros((H, W), dtype=bool)
    u, v = polygon_pixels(polygons, W, H)
    mask[v, u] = True
    axes[1].imshow(mask, cmap="gray")
    axes[1].set_title(f"region mask ({int(mask.sum())} px of {H * W})")
    whole, _, _ = view_cloud(view)
    axes[2].scatter(whole[:, 0], whole[:, 1], s=1, c="0.75", label=f"whole bin ({len(whole)} pts, not built)")
    axes[2].scatter(proposal.p_W[:, 0], proposal.p_W[:, 1], s=2, c="tab:orange",
                    label=f"region ({len(proposal.p_W)} pts, searched)")
    axes[2].set_aspect("equal")
    axes[2].set_xlabel("x_W (m)")
    axes[2].set_ylabel("y_W (m)")
    axes[2].legend(loc="best", fontsize=8)
    axes[2].set_title("clouds, seen from above" + (f" - fallback: {proposal.fallback}" if proposal.fallback else ""))
    for ax in axes[:2]:
        ax.axis("off")
    _save_fig(path, fig)
    plt.close(fig)
    return path.name


def _plot_cloud(path: Path, p_W: np.ndarray, X_WG, grasps) -> str:
    import matplotlib.pyplot as plt

    from fvitgrasp.geometry.gripper import WSG_50

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    p = p_W
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=2, c=p[:, 2], cmap="copper")
    if grasps is not None and len(grasps.grasps):
        for X in grasps.grasps.X_WG[grasps.feasible][:10]:
            c = X[:3, 3] + X[:3, 1] * (WSG_50.finger_tip_y - 0.02)
            ax.plot(*np.stack([c - X[:3, 0] * 0.05, c + X[:3, 0] * 0.05]).T, color="0.6", lw=0.8)
    if X_WG is not None:
        for box in WSG_50.collision_boxes():
            lo, hi = box
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            cw = corners @ X_WG[:3, :3].T + X_WG[:3, 3]
            for i in range(8):
                for j in range(i + 1, 8):
                    if bin(i ^ j).count("1") == 1:
                        ax.plot(*cw[[i, j]].T, color="tab:green", lw=1.2)
    lo, hi = p.min(axis=0) - 0.08, p.max(axis=0) + 0.08
    mid, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - r, mid[0] + r)
    ax.set_ylim(mid[1] - r, mid[1] + r)
    ax.set_zlim(mid[2] - r, mid[2] + r)
    ax.set_xlabel("x_W (m)")
    ax.set_ylabel("y_W (m)")
    ax.set_zlabel("z_W (m)")
    ax.set_title(f"cropped cloud ({len(p)} pts), chosen grasp (green), other candidates (grey)")
    _save_fig(path, fig)
    plt.close(fig)
    return path.name


# ------------------------------------------------------------------------------ trials
TIME_KEYS = ("t_render_s", "t_cloud_s", "t_perception_s", "t_detector_s", "t_grasp_search_s", "t_method_s",
             "t_planning_s", "t_start_to_plan_s", "t_method_to_plan_s", "t_first_render_s", "t_station_warmup_s",
             "t_wall_s", "sim_time_s", "t_execution_wall_s")
COUNT_KEYS = ("n_points_processed", "n_cloud_points", "n_grasp_candidates", "n_feasible_grasps",
              "n_region_fallbacks")


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max())}


def summarize(records: list[dict]) -> dict:
    """``summary.json``: success over all episodes and over the graspable ones (those not
    ended as ``ungraspable``), per object, time and count statistics, failures by reason."""
    n = len(records)
    graspable = [r for r in records if not r.get("ungraspable")]
    summary: dict = {"n_episodes": n,
                     "success_rate": (sum(r["success"] for r in records) / n) if n else None,
                     "n_graspable": len(graspable),
                     "success_rate_graspable": (sum(r["success"] for r in graspable) / len(graspable))
                     if graspable else None}
    per_object: dict = {}
    for r in records:
        per_object.setdefault(r["object"], []).append(r)
    summary["per_object"] = {}
    for k, rows in sorted(per_object.items()):
        g = [r for r in rows if not r.get("ungraspable")]
        summary["per_object"][k] = {"n": len(rows), "success_rate": sum(r["success"] for r in rows) / len(rows),
                                    "n_graspable": len(g),
                                    "success_rate_graspable": sum(r["success"] for r in g) / len(g) if g else None}
    times = {}
    for key in TIME_KEYS:
        vals = [r[key] for r in records if r.get(key) is not None]
        if vals:
            times[key] = _stats(vals)
    if records:
        times["t_grasp_search_plus_planning_s"] = _stats(
            [r.get("t_detector_s", 0.0) + r["t_grasp_search_s"] + r["t_planning_s"] for r in records])
    summary["times"] = times
    summary["counts"] = {key: _stats([r[key] for r in records]) for key in COUNT_KEYS
                         if records and all(r.get(key) is not None for r in records)}
    summary["n_fallbacks"] = int(sum(r.get("n_region_fallbacks", 0) for r in records))
    summary["n_tips"] = int(sum(r.get("n_tips", 0) for r in records))
    summary["n_straight_down"] = int(sum(r.get("n_straight_down", 0) for r in records))
    summary["n_turned_picks"] = int(sum(turned_picks(r.get("lift_turns_deg") or []) for r in records))
    failures: dict = {}
    for r in records:
        if not r["success"]:
            failures.setdefault(r["reason"].split(" (")[0], []).append(f"{r['object']}/seed{r['seed']}")
    summary["failures"] = failures
    return summary


def write_json(path: Path, obj) -> None:
    write_bytes_atomic(Path(path), json.dumps(obj, indent=2))
