"""Motion planning for one pick-and-place: keyframes by inverse kinematics, joined in joint space.

Given a grasp pose X_WG (gripper frame G = WSG ``body``, approach +y_G) the planner solves
Drake's ``InverseKinematics`` for the keyframes

    pre-grasp (backed off along -y_G) -> grasp -> lift -> pre-place -> place -> retreat

with joint limits, a position and an orientation constraint on G, a minimum distance to the
bins (a smaller one where the open fingers must reach into the bin) and a cost that keeps the
arm near the previous keyframe; the arm's own links must keep ``ARM_CLEARANCE`` from the bins
at every keyframe (checked after the solve; the plan is refused otherwise), and its own links
``SELF_CLEARANCE`` from each other at every keyframe and along every segment (see
:meth:`MotionPlanner.self_distance`). The place pose is
the grasp pose carried by the rigid map that takes the source bin onto the target bin (the
layout puts both at the same distance from the robot base), shifted so that the object's seen
centre lands above the target bin's centre and raised by a clearance: the object is set down
as it was picked up, in the middle of the bin.

Consecutive keyframes are joined by straight joint-space segments with zero velocity at each
keyframe (cubic Hermite, so every segment stays on its straight line and can be checked for
collisions by sampling it). The WSG opening follows a piecewise-linear schedule: open until
the grasp keyframe, closing to zero width over ``close_time`` (the fingers meet the object
slowly), then on to ``grip_command`` (below zero: the squeeze saturates at the force limit)
over ``squeeze_time``, held while carrying, open again at the place keyframe.

A keyframe pose that no configuration reaches (its wrist nearer the shoulder than the elbow
folds, or further than the straight arm: :mod:`fvitgrasp.sim.reach`) fails the plan before
any IK is solved. Every failure returns a :class:`Plan` with ``success=False`` and a
``reason``; nothing raises.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fvitgrasp.sim.reach import ShoulderWristReach
from fvitgrasp.sim.scenario import Scenario

KEYFRAMES = ("pregrasp", "grasp", "lift", "preplace", "place", "retreat")
GRASP_MIN_DISTANCE = 0.0005  # m the robot keeps from the bins at the grasp (and place) keyframe's IK
IK_INFLUENCE_DISTANCE = 0.02  # m beyond the bound at which the IK's distance constraint starts
# m the iiwa's own links keep from the bins at every keyframe. The IK's bound at the grasp and
# the place is 0.5 mm for every pair (the open fingers reach down beside the object), which
# also let the wrist stop 0.5 mm above a bin's rim: tracking it, the arm (~3 mm off its plan
# at the grasp) landed link 7 on the rim and the fingers closed 2 cm above the object. 5 mm
# refused plans that held (a gelatin box beside a wall, seed 2703: failed at 5 mm for both
# methods, picked at 0 and 2 mm), so the bound only rules out an arm on the rim.
ARM_CLEARANCE = 0.002
# m the iiwa's own links keep from each other (the pairs the plant does not filter: in practice
# the box collision shapes of links 5 and 7, which meet when joint 6 bends past ~1.7 rad, 7 mm
# apart at home). The planner's collision scene filters the robot's own pairs (they would make
# every distance constraint against the bins active), but the station's plant does not: a plan
# with joint 6 at 2.0 rad pressed link 7 into link 5 (up to 470 N) from the pre-grasp on, and
# the mustard bottle of drop seed 4504 fell out of the gripper while carried, for both methods.
SELF_CLEARANCE = 0.002
# degrees the keyframes away from the object (lift, pre-place: carrying it; retreat: empty)
# may turn the gripper from their pose's orientation when that keeps links 5 and 7 apart
# (``plan_pick_and_place(turn=True)``): raised 20-30 cm at the same tilt, a grasp taken from
# above at 30 degrees needs the wrist bent further than at the grasp. A last resort: turning
# while the object still touches the bin pried a cracker box (seed 4407) out of the pads.
CARRY_TILT_DEG = 20.0
TURNABLE = ("lift", "preplace", "retreat")
CARRIED = ("lift", "preplace", "place")  # the segments that end there move the object held
# SNOPT's major iterations for an IK with a distance bound (default 1000). Started from the
# unconstrained answer, a solve that succeeds converges in a few (about 1 ms, at most 20 over
# three wall-side scenes, the same successes at 100 as at 1000), while one that fails ran on
# for up to 0.2 s (0.11 s on average: 8 such failures were most of a hybrid pick's 1.1 s of
# planning beside a wall, drop seed 5107); at 100 a failure takes about 16 ms
IK_MAJOR_ITERATIONS = 100
# a keyframe's IK: G within this box (m, on each axis) of its position and this angle (rad) of its orientation
POS_TOL = 0.002
THETA_TOL = np.deg2rad(2.0)
# m the robot keeps from the bins along a move through given poses (:meth:`MotionPlanner.plan_through`,
# e.g. a tip: the closed fingertips sweep low, near the floor and a wall)
PATH_MIN_DISTANCE = 0.003


@dataclass
class Plan:
    """The result of planning one pick-and-place (or why there is none)."""

    success: bool
    reason: str = ""
    q_traj: object | None = None          # PiecewisePolynomial, 7 iiwa joint positions
    wsg_traj: object | None = None        # PiecewisePolynomial, WSG opening (m)
    keyframes: dict = field(default_factory=dict)   # name -> (7,) joint angles
    poses: dict = field(default_factory=dict)       # name -> X_WG (4,4)
    times: dict = field(default_factory=dict)       # name -> sim time of arrival (s)
    t_end: float = 0.0
    n_ik_solves: int = 0
    bent_at: str = ""  # a keyframe of ``TURNABLE`` where the wrist bent into itself (refused, see turn=)


def _translate(X: np.ndarray, d_W) -> np.ndarray:
    Y = X.copy()
    Y[:3, 3] += np.asarray(d_W, dtype=float)
    return Y


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    X = np.eye(4)
    X[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return X


def exclude_robot_self_collisions(plant, scene_graph, model_instances) -> None:
    """Filter collisions among the robot's own geometries (arm links and gripper).

    The iiwa's box collision shapes of links 5 and 7 sit within a centimetre of each other
    in ordinary poses, which would make every distance constraint against the *bins*
    meaningless; self-collision is left to the joint limits.
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    ids = []
    for instance in model_instances:
        for body_index in plant.GetBodyIndices(instance):
            ids += plant.GetCollisionGeometriesForBody(plant.get_body(body_index))
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ids)))


class MotionPlanner:
    """Keyframe IK and trajectory assembly on a collision scene of robot + bins (no object).

    Build once per scenario (a few hundred ms) and reuse for every grasp candidate.
    """

    def __init__(self, scenario: Scenario):
        from pydrake.systems.framework import DiagramBuilder

        from fvitgrasp.sim.station import add_scene

        self.scenario = scenario
        builder = DiagramBuilder()
        self.handles = add_scene(builder, scenario, with_robot=True, with_object=False)
        self.diagram = builder.Build()
        plant = self.plant = self.handles.plant
        exclude_robot_self_collisions(plant, self.handles.scene_graph,
                                      [self.handles.iiwa, self.handles.wsg])
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self.G = plant.GetFrameByName("body", self.handles.wsg)
        iiwa_joints = [plant.GetJointByName(f"iiwa_joint_{i}", self.handles.iiwa) for i in range(1, 8)]
        self.iiwa_q_index = np.array([j.position_start() for j in iiwa_joints])
        self.iiwa_v_index = np.array([j.velocity_start() for j in iiwa_joints])
        wsg_joints = [plant.GetJointByName(n, self.handles.wsg)
                      for n in ("left_finger_sliding_joint", "right_finger_sliding_joint")]
        self.wsg_q_index = np.array([j.position_start() for j in wsg_joints])
        self.q_lower = plant.GetPositionLowerLimits()[self.iiwa_q_index]
        self.q_upper = plant.GetPositionUpperLimits()[self.iiwa_q_index]
        self.v_max = plant.GetVelocityUpperLimits()[self.iiwa_v_index]
        self.open_width = scenario.gripper.open_width
        self.n_ik = 0
        self.reach = ShoulderWristReach.from_planner(self)  # None: not an S-R-S arm, no test
        # The robot alone, unfiltered but for Drake's default (bodies joined by a joint or a
        # weld): its own links' distances, as the station's plant sees them. Same positions
        # (iiwa 7 + WSG 2) in the same order as ``plant``'s.
        robot_builder = DiagramBuilder()
        self.robot_handles = add_scene(robot_builder, scenario, with_robot=True, with_object=False,
                                       with_environment=False)
        self.robot_diagram = robot_builder.Build()
        self.robot_context = self.robot_diagram.CreateDefaultContext()
        self.robot_plant_context = self.robot_handles.plant.GetMyMutableContextFromRoot(self.robot_context)
        if self.robot_handles.plant.num_positions() != plant.num_positions():
            raise RuntimeError("the robot-only plant's positions differ from the planner plant's")
        inspector = self.handles.scene_graph.model_inspector()
        arm_bodies = {int(i) for i in plant.GetBodyIndices(self.handles.iiwa)}
        self._arm_geometries = {
            g for g in inspector.GetAllGeometryIds()
            if (body := plant.GetBodyFromFrameId(inspector.GetFrameId(g))) is not None
            and int(body.index()) in arm_bodies}

    # ------------------------------------------------------------------ helpers
    def full_q(self, q7: np.ndarray, width: float | None = None) -> np.ndarray:
        """Plant positions (iiwa + fingers) for iiwa angles ``q7`` and WSG opening ``width``."""
        width = self.open_width if width is None else width
        q = np.zeros(self.plant.num_positions())
        q[self.iiwa_q_index] = q7
        q[self.wsg_q_index] = [-width / 2, width / 2]
        return q

    def X_WG(self, q7: np.ndarray) -> np.ndarray:
        """Forward kinematics: pose of the gripper frame for iiwa angles ``q7``."""
        self.plant.SetPositions(self.plant_context, self.full_q(q7))
        return self.G.CalcPoseInWorld(self.plant_context).GetAsMatrix4()

    def _close_pairs(self, q7: np.ndarray, width: float | None, max_distance: float) -> list:
        """The geometry pairs (robot vs. bins; the robot's own pairs are filtered) closer than
        ``max_distance`` at iiwa angles ``q7`` and WSG opening ``width``."""
        self.plant.SetPositions(self.plant_context, self.full_q(q7, width))
        sg = self.handles.scene_graph
        query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(self.context))
        return query.ComputeSignedDistancePairwiseClosestPoints(max_distance)

    def min_distance(self, q7: np.ndarray, width: float | None = None, max_distance: float = 0.05) -> float:
        """Smallest signed distance between robot/gripper geometry and anything else
        (bins, other links), capped at ``max_distance``."""
        return min((p.distance for p in self._close_pairs(q7, width, max_distance)), default=max_distance)

    def arm_distance(self, q7: np.ndarray, width: float | None = None, max_distance: float = 0.05) -> float:
        """Smallest signed distance between the iiwa's own links (not the gripper) and the
        bins, capped at ``max_distance``."""
        arm = self._arm_geometries
        return min((p.distance for p in self._close_pairs(q7, width, max_distance)
                    if p.id_A in arm or p.id_B in arm), default=max_distance)

    def self_distance(self, q7: np.ndarray, width: float | None = None, max_distance: float = 0.05) -> float:
        """Smallest signed distance between two of the robot's own geometries that the
        station's plant lets touch (links 5 and 7 in practice), capped at ``max_distance``."""
        sg = self.robot_handles.scene_graph
        self.robot_handles.plant.SetPositions(self.robot_plant_context, self.full_q(q7, width))
        query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(self.robot_context))
        return min((p.distance for p in query.ComputeSignedDistancePairwiseClosestPoints(max_distance)),
                   default=max_distance)

    def self_clear(self, q7: np.ndarray, width: float | None = None) -> bool:
        """Whether the robot's own links keep ``SELF_CLEARANCE`` apart at iiwa angles ``q7``."""
        return self.self_distance(q7, width, max_distance=SELF_CLEARANCE + 0.01) >= SELF_CLEARANCE

    def segment_clear(self, qa: np.ndarray, qb: np.ndarray, margin: float, width: float | None = None,
                      step: float = 0.05, self_step: float = 0.25) -> bool:
        """Whether the straight joint-space segment qa -> qb keeps ``margin`` from the bins
        (sampled every ``step`` rad of the largest joint motion; ``margin`` 0: not checked) and
        ``SELF_CLEARANCE`` between the robot's own links (every ``self_step`` rad: their
        distance follows mostly joint 6's bend, which changes linearly along a straight
        joint-space segment between two keyframes already checked), end points excluded."""
        span = float(np.max(np.abs(qb - qa)))
        checks = [(self_step, lambda q: self.self_clear(q, width))]
        if margin > 0:
            checks.append((step, lambda q: self.min_distance(q, width, max_distance=margin + 0.01) >= margin))
        for h, clear in checks:
            n = max(2, int(np.ceil(span / h)))
            if not all(clear(qa + s * (qb - qa)) for s in np.linspace(0, 1, n + 1)[1:-1]):
                return False
        return True

    # ------------------------------------------------------------------ IK
    def solve_ik(self, X_WG_target: np.ndarray, q_seed: np.ndarray, *, pos_tol: float = POS_TOL,
                 theta_tol: float = THETA_TOL, min_distance: float | None = 0.01,
                 width: float | None = None) -> np.ndarray | None:
        """iiwa angles putting G at ``X_WG_target`` (within the tolerances) near ``q_seed``
        and at least ``min_distance`` from the bins, or ``None`` when the solver finds none.

        Solved first without the distance constraint (2-3x cheaper: no signed-distance
        gradients): the answer stands when one distance query finds every pair at least
        ``min_distance`` plus the constraint's influence distance apart -- there Drake's
        constraint (a smoothed max of penalties over the pairs closer than that) is exactly
        zero with zero gradient, so the constrained problem has the same optimum; otherwise the
        constrained problem is solved, started from it; when that solve stops short (its
        iteration limit) while the answer it started from keeps ``min_distance`` (closer than
        the influence distance, not closer than the bound), that answer stands: it keeps the
        bound the constraint stands for, and it is the best pose-matching answer near the seed
        (Drake's smooth over-max of the pairs' penalties is conservative and can refuse such an
        answer when several pairs are near the bound). When the unconstrained solve finds
        nothing, the constrained one (whose feasible set is a subset) is not tried: an
        unreachable candidate costs one cheap solve, and one whose wrist the elbow cannot
        bring to the pose (:meth:`out_of_reach`) costs none.

        The robot's own links are not kept apart here: the wrist's bend that brings links 5
        and 7 together follows from the target pose (random restarts found no other answer
        with less bend), so the plan checks them instead (:meth:`self_distance`) and, asked to
        (``plan_pick_and_place(turn=True)``), lets the keyframes away from the object turn
        (:meth:`_relieve_wrist`)."""
        width = self.open_width if width is None else width
        if self.out_of_reach(X_WG_target, pos_tol, theta_tol):
            return None
        q = self._solve_ik(X_WG_target, q_seed, q_seed, pos_tol, theta_tol, None, width)
        if q is None or min_distance is None:
            return q
        clear = min_distance + IK_INFLUENCE_DISTANCE
        distance = self.min_distance(q, width, max_distance=clear + 0.01)
        if distance >= clear:
            return q
        constrained = self._solve_ik(X_WG_target, q_seed, q, pos_tol, theta_tol, min_distance, width)
        if constrained is None and distance >= min_distance:
            # the solver stopped short, but the answer it started from keeps the bound
            return q
        return constrained

    def out_of_reach(self, X_WG: np.ndarray, pos_tol: float = POS_TOL, theta_tol: float = THETA_TOL) -> str:
        """Why no configuration can put G at ``X_WG`` within the tolerances, found without an
        IK solve (:class:`~fvitgrasp.sim.reach.ShoulderWristReach`); "" when that test
        cannot tell (the pose may still have no configuration)."""
        return "" if self.reach is None else self.reach.refusal(X_WG, pos_tol, theta_tol)

    def _relieve_wrist(self, X_WG_target: np.ndarray, q_seed: np.ndarray, q: np.ndarray,
                       min_distance: float | None, width: float) -> np.ndarray | None:
        """A keyframe away from the object whose answer ``q`` brings the robot's own links closer than
        ``SELF_CLEARANCE``, solved again with that bound (on the robot-only plant) and the
        gripper free to turn up to ``CARRY_TILT_DEG`` from ``X_WG_target``; None if none."""
        q2 = self._solve_ik(X_WG_target, q_seed, q, POS_TOL, np.deg2rad(CARRY_TILT_DEG), min_distance, width,
                            self_clearance=True)
        return q2 if q2 is not None and self.self_clear(q2, width) else None

    def _solve_ik(self, X_WG_target: np.ndarray, q_seed: np.ndarray, q_guess: np.ndarray, pos_tol: float,
                  theta_tol: float, min_distance: float | None, width: float,
                  self_clearance: bool = False) -> np.ndarray | None:
        """One ``InverseKinematics`` program: G's pose within the tolerances, joint limits, the
        fingers at ``width``, optionally the bins' distance bound and the robot's own links'
        ``SELF_CLEARANCE``; cost ``|q - q_seed|^2``, started at ``q_guess``."""
        from pydrake.math import RotationMatrix
        from pydrake.multibody.inverse_kinematics import InverseKinematics, MinimumDistanceLowerBoundConstraint
        from pydrake.solvers import SnoptSolver, Solve, SolverOptions

        self.n_ik += 1
        self.plant.SetPositions(self.plant_context, self.full_q(q_guess, width))
        ik = InverseKinematics(self.plant, self.plant_context, with_joint_limits=True)
        q = ik.q()
        p = np.asarray(X_WG_target[:3, 3], dtype=float)
        ik.AddPositionConstraint(self.G, np.zeros(3), self.plant.world_frame(), p - pos_tol, p + pos_tol)
        ik.AddOrientationConstraint(self.plant.world_frame(), RotationMatrix(X_WG_target[:3, :3]),
                                    self.G, RotationMatrix(), theta_tol)
        if min_distance is not None:
            ik.AddMinimumDistanceLowerBoundConstraint(min_distance, IK_INFLUENCE_DISTANCE)
        prog = ik.get_mutable_prog()
        if self_clearance:
            self.robot_handles.plant.SetPositions(self.robot_plant_context, self.full_q(q_guess, width))
            prog.AddConstraint(MinimumDistanceLowerBoundConstraint(
                self.robot_handles.plant, SELF_CLEARANCE, self.robot_plant_context,
                influence_distance_offset=IK_INFLUENCE_DISTANCE), q)
        finger = np.array([-width / 2, width / 2])
        prog.AddBoundingBoxConstraint(finger, finger, q[self.wsg_q_index])
        prog.AddQuadraticErrorCost(np.eye(len(self.iiwa_q_index)), q_seed, q[self.iiwa_q_index])
        prog.SetInitialGuess(q, self.full_q(q_guess, width))
        options = None
        if min_distance is not None or self_clearance:
            options = SolverOptions()
            options.SetOption(SnoptSolver.id(), "Major iterations limit", IK_MAJOR_ITERATIONS)
        result = Solve(prog, solver_options=options)
        if not result.is_success():
            return None
        return np.asarray(result.GetSolution(q))[self.iiwa_q_index]

    # ------------------------------------------------------------------ the plan
    def place_map(self, source_bin: str, target_bin: str, object_centre_W=None) -> np.ndarray:
        """X_W(W'): the rigid map that carries the source bin onto the target bin; with
        ``object_centre_W`` also shifted horizontally so that this point lands above the
        target bin's centre (an object picked beside a wall or in a corner is set down in
        the middle, away from the rims, whatever its pose in the source bin)."""
        X_WB1 = self.scenario.bin(source_bin).X_WB()
        X_WB2 = self.scenario.bin(target_bin).X_WB()
        X = X_WB2 @ np.linalg.inv(X_WB1)
        if object_centre_W is not None:
            c = X[:3, :3] @ np.asarray(object_centre_W, dtype=float) + X[:3, 3]
            X[:2, 3] += X_WB2[:2, 3] - c[:2]
        return X

    def segment_time(self, qa: np.ndarray, qb: np.ndarray, min_time: float, carrying: bool = False) -> float:
        """Duration of a cubic segment qa -> qb whose peak speed (1.5 x mean) stays within a
        fraction of each joint's velocity limit (``timings.carry_speed_fraction`` while
        ``carrying`` the object, else ``max_joint_speed_fraction``)."""
        tm = self.scenario.timings
        frac = tm.carry_speed_fraction if carrying else tm.max_joint_speed_fraction
        return float(max(min_time, np.max(1.5 * np.abs(qb - qa) / (frac * self.v_max))))

    def plan_pick_and_place(self, X_WG_grasp: np.ndarray, q_start: np.ndarray, t_start: float,
                            source_bin: str, target_bin: str, lift_z: float,
                            object_centre_W=None, *, turn: bool = False) -> Plan:
        """Plan one pick at ``X_WG_grasp`` in ``source_bin`` and a place in ``target_bin``.

        ``lift_z`` is the world height the gripper frame rises to before moving across (the
        caller derives it from the object's cloud so the object clears the rims).
        ``object_centre_W`` (the seen object's centre) is set down above the target bin's
        centre (see :meth:`place_map`); None keeps the mirrored pose. Both symmetric
        versions of the grasp (rotated by pi about the approach axis) are tried. ``turn``
        lets the lift, the pre-place and the retreat turn the gripper by up to
        ``CARRY_TILT_DEG`` where their pose would bend the wrist into itself (else such a
        plan is refused); the episode asks for it only when no candidate plans without.
        """
        tm = self.scenario.timings
        gr = self.scenario.gripper
        n_ik0 = self.n_ik
        approach_W = X_WG_grasp[:3, 1]
        X_place_map = self.place_map(source_bin, target_bin, object_centre_W)
        # seeds for the place keyframes: the pick's, turned by the bins' yaw about the base
        base_yaw = self._base_yaw(self.place_map(source_bin, target_bin))
        last_reason = "inverse kinematics found no pre-grasp configuration"
        bent_at = ""
        for flip in (0.0, np.pi):  # the gripper is symmetric about its approach axis
            X_grasp = X_WG_grasp @ _rot_y(flip)
            poses = {
                "pregrasp": _translate(X_grasp, -gr.pregrasp_distance * approach_W),
                "grasp": X_grasp,
            }
            poses["lift"] = _translate(X_grasp, [0, 0, max(lift_z - X_grasp[2, 3], 0.05)])
            poses["preplace"] = X_place_map @ poses["lift"]
            poses["place"] = _translate(X_place_map @ X_grasp, [0, 0, tm.place_clearance])
            poses["retreat"] = _translate(poses["place"], -gr.pregrasp_distance * (X_place_map[:3, :3] @ approach_W))
            poses["retreat"][2, 3] = max(poses["retreat"][2, 3], poses["preplace"][2, 3] - 0.1)
            plan = self._plan_keyframes(poses, q_start, t_start, base_yaw, turn=turn)
            if plan.success:  # the first feasible version is taken (keeps planning fast)
                plan.n_ik_solves = self.n_ik - n_ik0
                return plan
            last_reason = plan.reason
            bent_at = bent_at or plan.bent_at
        return Plan(False, last_reason, n_ik_solves=self.n_ik - n_ik0, bent_at=bent_at)

    def plan_through(self, poses: list, q_start: np.ndarray, t_start: float, *, width: float = 0.0,
                     min_distance: float = PATH_MIN_DISTANCE, step_time: float = 0.4) -> Plan:
        """A move with the fingers held at ``width`` through the gripper poses ``poses`` in
        order (e.g. :class:`fvitgrasp.sim.tipping.TipMove`'s), then home, the gripper opening
        again on the way home.

        Each pose is solved by IK seeded with the one before (so consecutive poses a few
        centimetres apart give a short joint-space step, close to the straight line between
        them), keeping ``min_distance`` from the bins; every configuration keeps
        ``ARM_CLEARANCE`` (arm vs. bins) and ``SELF_CLEARANCE``, every segment keeps
        ``min_distance`` from the bins and the arm off itself. The object is not in the
        planner's scene: the poses are meant to touch it. Keyframes are named ``"p0"``, ...
        and ``"home"``; the segments to the first pose, down to the second, to the last and
        home take at least ``min_segment_time``, the others ``step_time``."""
        from pydrake.trajectories import PiecewisePolynomial

        tm = self.scenario.timings
        n_ik0 = self.n_ik
        home = np.asarray(self.scenario.iiwa_home, dtype=float)
        q_prev = np.asarray(q_start, dtype=float)
        keyframes = {}
        for i, X in enumerate(poses):
            name = f"p{i}"
            q = self.solve_ik(X, q_prev, min_distance=min_distance, width=width)
            if q is None:
                return Plan(False, f"inverse kinematics found no configuration for pose {i} of {len(poses)}",
                            n_ik_solves=self.n_ik - n_ik0)
            if self.arm_distance(q, width, max_distance=ARM_CLEARANCE + 0.01) < ARM_CLEARANCE:
                return Plan(False, f"the arm comes within {ARM_CLEARANCE * 1e3:g} mm of a bin at pose {i}",
                            n_ik_solves=self.n_ik - n_ik0)
            if not self.self_clear(q, width):
                return Plan(False, f"the arm's own links come within {SELF_CLEARANCE * 1e3:g} mm of each other "
                                   f"at pose {i}", n_ik_solves=self.n_ik - n_ik0)
            if not self.segment_clear(q_prev, q, min_distance, width):
                return Plan(False, f"the joint-space path to pose {i} collides with the bins or the arm itself",
                            n_ik_solves=self.n_ik - n_ik0)
            keyframes[name] = q
            q_prev = q
        if not self.segment_clear(q_prev, home, min_distance, width):
            return Plan(False, "the joint-space path home collides with the bins or the arm itself",
                        n_ik_solves=self.n_ik - n_ik0)
        keyframes["home"] = home
        names = list(keyframes)
        n = len(names)
        long_moves = (0, 1, n - 2, n - 1)  # to the first pose, down from it, the lift, home
        q_traj, times = self._timed_path([q_start] + [keyframes[k] for k in names], t_start,
                                         [tm.min_segment_time if k in long_moves else step_time for k in range(n)])
        ow = self.open_width
        t_closed = min(t_start + tm.close_time, times[1])
        t_end = times[-1]
        wsg_t = [t_start, t_closed, times[-2], min(times[-2] + tm.open_time, t_end)]  # open on the way home
        wsg_traj = PiecewisePolynomial.FirstOrderHold(np.array(wsg_t), np.array([[ow, width, width, ow]]))
        arrival = dict(zip(names, times[1:]))
        return Plan(True, "", q_traj, wsg_traj, keyframes, dict(zip(names[:-1], poses)), arrival,
                    t_end=t_end, n_ik_solves=self.n_ik - n_ik0)

    def joint_path(self, qs: list, t_start: float):
        """(trajectory, t_end): straight joint-space segments through the configurations
        ``qs`` (stopping at each), timed like the pick-and-place segments."""
        traj, times = self._timed_path(qs, t_start, [self.scenario.timings.min_segment_time] * (len(qs) - 1))
        return traj, times[-1]

    def _timed_path(self, qs: list, t_start: float, min_times: list) -> tuple[object, list]:
        """(trajectory, arrival times from ``t_start`` on): cubic segments with zero velocity
        at each of the configurations ``qs``, segment ``k`` taking at least ``min_times[k]``
        (:meth:`segment_time`)."""
        from pydrake.trajectories import PiecewisePolynomial

        qs = [np.asarray(q, dtype=float) for q in qs]
        times = [t_start]
        for qa, qb, min_time in zip(qs[:-1], qs[1:], min_times):
            times.append(times[-1] + self.segment_time(qa, qb, min_time))
        Q = np.column_stack(qs)
        return PiecewisePolynomial.CubicHermite(np.array(times), Q, np.zeros_like(Q)), times

    def hold_open(self, t_start: float, t_end: float):
        """A WSG schedule that keeps the gripper open from ``t_start`` to ``t_end``."""
        from pydrake.trajectories import PiecewisePolynomial

        w = np.full((1, 2), self.open_width)
        return PiecewisePolynomial.FirstOrderHold(np.array([t_start, max(t_end, t_start + 1e-3)]), w)

    def _configuration(self, name: str, X_WG: np.ndarray, seed: np.ndarray, min_dist: float, width: float,
                       turn: bool) -> tuple[np.ndarray | None, Plan | None]:
        """Keyframe ``name``'s configuration for the pose ``X_WG`` (IK from ``seed``), clear of the
        bins by ``ARM_CLEARANCE`` and of the arm itself (with ``turn``, a keyframe of
        ``TURNABLE`` may turn to keep the links apart): ``(q, None)``, or ``(None, the failed
        plan saying why)``."""
        q = self.solve_ik(X_WG, seed, min_distance=min_dist,
                          width=self.open_width if name in ("grasp", "place") else width)
        if q is None:
            return None, Plan(False, f"inverse kinematics found no {name} configuration")
        self_clear = self.self_clear(q, width)
        if not self_clear and turn and name in TURNABLE:
            q = self._relieve_wrist(X_WG, seed, q, min_dist, width)
            if q is None:
                return None, Plan(False, f"the arm's own links come within {SELF_CLEARANCE * 1e3:g} mm of each "
                                         f"other at the {name} configuration, also turned by {CARRY_TILT_DEG:g} deg")
            self_clear = True  # _relieve_wrist answers only a clear configuration
        if self.arm_distance(q, width, max_distance=ARM_CLEARANCE + 0.01) < ARM_CLEARANCE:
            return None, Plan(False, f"the arm comes within {ARM_CLEARANCE * 1e3:g} mm of a bin at the {name} "
                                     f"configuration")
        if not self_clear:
            return None, Plan(False, f"the arm's own links come within {SELF_CLEARANCE * 1e3:g} mm of each "
                                     f"other at the {name} configuration", bent_at=name if name in TURNABLE else "")
        return q, None

    def _turned_by_base(self, q: np.ndarray, base_yaw: float) -> np.ndarray:
        """``q`` with joint 1 turned by ``base_yaw`` (within its limits): a place-side keyframe's
        seed from its pick-side twin's configuration."""
        seed = np.array(q, dtype=float)
        seed[0] = np.clip(seed[0] + base_yaw, self.q_lower[0], self.q_upper[0])
        return seed

    @staticmethod
    def _base_yaw(X_map: np.ndarray) -> float | None:
        """The angle of ``X_map`` when it is a rotation about the world z axis through the
        robot base (then turning joint 1 by it carries a pick configuration to the place)."""
        R, p = X_map[:3, :3], X_map[:3, 3]
        if np.linalg.norm(p) > 1e-6 or abs(R[2, 2] - 1.0) > 1e-9:
            return None
        return float(np.arctan2(R[1, 0], R[0, 0]))

    def _plan_keyframes(self, poses: dict, q_start: np.ndarray, t_start: float,
                        base_yaw: float | None = None, turn: bool = False) -> Plan:
        from pydrake.trajectories import PiecewisePolynomial

        tm = self.scenario.timings
        closed = 0.0
        # (name, min bin distance for IK, WSG width while there, margin for the path into it)
        spec = [
            ("pregrasp", 0.01, self.open_width, 0.005),
            ("grasp", GRASP_MIN_DISTANCE, self.open_width, 0.0),
            ("lift", 0.01, closed, 0.0),
            ("preplace", 0.01, closed, 0.005),
            ("place", GRASP_MIN_DISTANCE, closed, 0.0),
            ("retreat", 0.005, self.open_width, 0.0),
        ]
        for name, *_ in spec:
            # a keyframe no configuration reaches fails the plan whatever is solved before it
            why = self.out_of_reach(poses[name])
            if why:
                return Plan(False, f"the {name} pose is out of the arm's reach: {why}")
        keyframes = {}
        q_prev = np.asarray(q_start, dtype=float)
        mirror = {"preplace": "lift", "place": "grasp", "retreat": "pregrasp"}
        early = {}  # keyframe name -> its configuration, solved ahead of its turn
        for name, min_dist, width, path_margin in spec:
            if name in early:
                q = early.pop(name)
            else:
                seed = q_prev
                if base_yaw is not None and name in mirror:
                    seed = self._turned_by_base(keyframes[mirror[name]], base_yaw)
                q, failed = self._configuration(name, poses[name], seed, min_dist, width, turn)
                if failed is not None:
                    return failed
            if not self.segment_clear(q_prev, q, path_margin, width):
                return Plan(False, f"the joint-space path to {name} collides with the bins or the arm itself")
            keyframes[name] = q
            q_prev = q
            if name == "grasp" and base_yaw is not None:
                # The place's configuration depends on the grasp's alone (its seed mirrors it)
                # and no turn relieves it, so it is solved now: a set-down out of reach (a
                # grasp tilted by 50 degrees over the far side of the bin) is refused after one
                # more solve instead of after the lift's and the pre-place's too. The plans
                # are the same; only such refusals are cheaper.
                _, place_dist, place_width, _ = spec[KEYFRAMES.index("place")]
                early["place"], failed = self._configuration("place", poses["place"], self._turned_by_base(q, base_yaw),
                                                             place_dist, place_width, turn)
                if failed is not None:
                    return failed

        # timing: stop at every keyframe; hold while the gripper closes / opens
        times = [t_start]
        qs = [np.asarray(q_start, dtype=float)]
        arrival = {}
        t = t_start
        for name, *_ in spec:
            slow = name in ("grasp", "place")
            t += self.segment_time(qs[-1], keyframes[name], tm.min_segment_time * (1.6 if slow else 1.0),
                                   carrying=name in CARRIED)
            times.append(t)
            qs.append(keyframes[name])
            arrival[name] = t
            hold = (tm.close_time + tm.squeeze_time if name == "grasp"
                    else tm.open_time if name == "place" else 0.0)
            if hold > 0:
                t += hold
                times.append(t)
                qs.append(keyframes[name])
        Q = np.column_stack(qs)
        q_traj = PiecewisePolynomial.CubicHermite(np.array(times), Q, np.zeros_like(Q))
        ow = self.open_width
        grip = self.scenario.gripper.grip_command
        t_closed = arrival["grasp"] + tm.close_time
        wsg_t = [t_start, arrival["grasp"], t_closed, t_closed + tm.squeeze_time,
                 arrival["place"], arrival["place"] + tm.open_time, t + tm.final_settle_time]
        wsg_w = [ow, ow, closed, grip, grip, ow, ow]
        wsg_traj = PiecewisePolynomial.FirstOrderHold(np.array(wsg_t), np.array(wsg_w).reshape(1, -1))
        return Plan(True, "", q_traj, wsg_traj, keyframes, poses, arrival, t_end=t)
