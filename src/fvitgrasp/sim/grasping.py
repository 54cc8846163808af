"""Grasp selection around :mod:`fvitgrasp.geometry.antipodal`, with Drake-side collision checks.

:func:`search_grasps` runs the vectorised antipodal sampler on a bin's cloud (the bin's walls
and floor passed to it as world boxes, so it already rejects fingers inside them), then checks
the best candidates again with Drake's own collision geometry: a scratch ``MultibodyPlant``
holds a free-floating WSG 50 (fingers fully open) and the bins, and
``ComputeSignedDistancePairwiseClosestPoints`` on its ``SceneGraph`` gives each candidate's
clearance at the grasp and at the pre-grasp pose. Candidates are ranked (lever arm of
gravity about the closing axis, level closing axis, spare opening; see
:func:`search_grasps`); those that approach from below, hold only one visible face between
the fingers or touch a bin are dropped, checked best ranked first until
``GraspSearchSettings.max_feasible`` have passed (the stopping rule). The survivors, best
first, go to the motion planner, which tries them in order.

Gripper dimensions come from one :class:`~fvitgrasp.geometry.gripper.GripperSpec`.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from fvitgrasp.geometry.antipodal import AntipodalGrasps, sample_antipodal_grasps
from fvitgrasp.geometry.camera import transform_points
from fvitgrasp.geometry.gripper import WSG_50, GripperSpec
from fvitgrasp.sim.planner import GRASP_MIN_DISTANCE, IK_INFLUENCE_DISTANCE
from fvitgrasp.sim.scenario import BinSpec, Scenario


@dataclass
class GraspSearchSettings:
    """Settings of the antipodal search (see ``sample_antipodal_grasps``) and the filters."""

    n_seeds: int = 120
    n_top_seeds: int = 24              # extra seeds on upward faces: straight-down approaches
                                       # at yaws from the preferred closing axis (see below)
    seeds_per_point: float | None = 0.12  # the stopping rule: seeds scale with the searched
                                       # cloud (0.12 per point, at least min_seeds, at most
                                       # n_seeds / n_top_seeds); None: always the maxima
    min_seeds: int = 30
    n_rotations: int = 5
    depths: tuple = (0.0, 0.012, 0.025, 0.04)
    seed_max_normal_z: float = 0.9     # seed only where |n_z| < this (see search_grasps)
    max_roll_deg: float = 60.0
    max_grasps: int = 100
    min_top_down: float = 0.2          # y_G . (-z_W): reject approaches from the side / below
    clearance: float = 0.006           # Drake-side minimum distance gripper <-> bins (m)
    min_width: float = 0.012           # cloud extent between the fingers (m), see search_grasps
    landing_depth: float = 0.02        # m beyond each open fingertip, in its footprint, where a cloud
                                       # point means the finger comes down on the object (wider than the
                                       # opening there, see fingers_land_on_points): such candidates
                                       # are tried after every other feasible one; 0: off
    top_down_weight: float = 0.5
    com_weight: float = 0.5            # ranking penalty per cm of lever arm to the footprint's centre
    level_weight: float = 0.5          # ranking penalty for a tilted closing axis, |x_G . z_W|
    width_margin: float = 0.03         # free opening (m) wanted beside the object ...
    width_weight: float = 0.3          # ... and the ranking penalty per cm it falls short
    min_grip_depth: float = 0.015     # pads' middle this far below the object's top between them
    depth_weight: float = 0.3          # ... and the ranking penalty per cm it falls short
    min_pad_overlap: float = 0.005     # m of the pads that must reach below that top (else dropped:
                                       # pads that close above the object catch nothing)
    axis_weight: float = 1.0           # ranking penalty x |sin| of the angle between the
                                       # horizontal closing axis and the preferred one
    top_face_axis_weight: float = 2.0  # the same for straight-down candidates from upward faces,
                                       # which see nothing of the sides they close on (see below)
    jaws_clear: bool = True            # a bin wall between the open jaws rejects a candidate
    free_clearance: float = GRASP_MIN_DISTANCE + IK_INFLUENCE_DISTANCE  # gripper <-> bins at the
                                       # grasp beyond which the planner's IK needs no distance constraint
    near_wall_weight: float = 0.3      # among the first planner_tries: penalty for a grasp pose nearer
                                       # than that (its constrained IK solve took up to 0.13 s)
    planner_tries: int = 8             # candidates the planner tries per pick (EpisodeOptions)
    max_feasible: int | None = 8       # stop checking once this many, best ranked, passed
                                       # (the planner tries 8 per pick); None: check them all


@dataclass
class GraspSearchResult:
    """The sampler's output and which of its candidates survived the Drake-side checks."""

    grasps: AntipodalGrasps
    feasible: np.ndarray                 # (K,) bool, same order as ``grasps``
    clearance: np.ndarray                # (K,) metres (grasp and pre-grasp pose); NaN: not
                                         # checked (the search stopped, see max_feasible)
    reason: str = ""                     # why nothing is feasible (empty when something is)
    rank_score: np.ndarray | None = None  # (K,) the score the candidates are ordered by

    @property
    def X_WG(self) -> np.ndarray:
        """Feasible candidate poses, best first: (F, 4, 4)."""
        return self.grasps.X_WG[self.feasible]

    @property
    def order(self) -> np.ndarray:
        return np.flatnonzero(self.feasible)


def bin_obstacle_boxes(spec: BinSpec, wall_thickness: float = 0.015) -> np.ndarray:
    """World boxes (5, 2, 3) ``[lo, hi]`` of the bin's floor and four walls (exact for bins
    yawed by multiples of 90 degrees). Every search asks for them: they are computed once
    per bin geometry (a read-only array)."""
    return _bin_boxes(spec.X_WB().tobytes(), tuple(float(a) for a in spec.inner_size), float(spec.floor_height),
                      float(wall_thickness))


@functools.lru_cache(maxsize=32)
def _bin_boxes(X_WB_bytes: bytes, inner_size: tuple, floor_height: float, t: float) -> np.ndarray:
    ix, iy, iz = inner_size
    hx, hy = ix / 2, iy / 2
    top = floor_height + iz
    boxes_B = [
        [[-hx - t, -hy - t, 0.0], [hx + t, hy + t, floor_height]],  # floor
        [[hx, -hy - t, 0.0], [hx + t, hy + t, top]],                # +x wall
        [[-hx - t, -hy - t, 0.0], [-hx, hy + t, top]],              # -x wall
        [[-hx - t, hy, 0.0], [hx + t, hy + t, top]],                # +y wall
        [[-hx - t, -hy - t, 0.0], [hx + t, -hy, top]],              # -y wall
    ]
    X_WB = np.frombuffer(X_WB_bytes, dtype=float).reshape(4, 4)
    out = []
    for lo, hi in boxes_B:
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        cw = transform_points(X_WB, corners)
        out.append([cw.min(axis=0), cw.max(axis=0)])
    boxes = np.asarray(out)
    boxes.flags.writeable = False
    return boxes


class GripperCollisionChecker:
    """Clearance of a free-floating, fully open WSG 50 from the bins, by Drake's SceneGraph.

    Build once per scenario (about 0.1 s) and reuse; each query moves the gripper body in a
    scratch context and asks for the closest geometry pairs within a small distance.
    """

    def __init__(self, scenario: Scenario, width: float | None = None):
        from pydrake.math import RigidTransform
        from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
        from pydrake.systems.framework import DiagramBuilder

        from fvitgrasp.sim.models import BIN_URL, WSG_URL, make_parser
        from fvitgrasp.sim.station import rigid_transform

        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
        parser = make_parser(plant, scenario.object)
        parser.SetAutoRenaming(True)
        (wsg,) = parser.AddModels(url=WSG_URL)
        for spec in scenario.bins:
            (b,) = parser.AddModels(url=BIN_URL)
            plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("bin_base", b), rigid_transform(spec.X_WB()))
        plant.Finalize()
        self.plant, self.scene_graph = plant, scene_graph
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self.sg_context = scene_graph.GetMyContextFromRoot(self.context)
        self.body = plant.GetBodyByName("body", wsg)
        width = scenario.gripper.open_width if width is None else width
        plant.GetJointByName("left_finger_sliding_joint", wsg).set_translation(self.plant_context, -width / 2)
        plant.GetJointByName("right_finger_sliding_joint", wsg).set_translation(self.plant_context, width / 2)
        self._RigidTransform = RigidTransform

    def clearance(self, X_WG: np.ndarray, max_distance: float = 0.02) -> np.ndarray:
        """(K,) smallest distance (m, negative = penetration) between the gripper at each pose
        and the bins, capped at ``max_distance``."""
        X_WG = np.asarray(X_WG, dtype=float).reshape(-1, 4, 4)
        out = np.full(len(X_WG), max_distance)
        for i, X in enumerate(X_WG):
            self.plant.SetFreeBodyPose(self.plant_context, self.body, self._RigidTransform(X))
            query = self.scene_graph.get_query_output_port().Eval(self.sg_context)
            pairs = query.ComputeSignedDistancePairwiseClosestPoints(max_distance)
            if pairs:
                out[i] = min(p.distance for p in pairs)
        return out


def search_grasps(p_W: np.ndarray, n_W: np.ndarray, scenario: Scenario, bin_name: str,
                  rng: np.random.Generator, checker: GripperCollisionChecker,
                  settings: GraspSearchSettings | None = None, gripper: GripperSpec = WSG_50,
                  seed_mask: np.ndarray | None = None,
                  closing_axis_W: np.ndarray | None = None,
                  object_centre_W: np.ndarray | None = None,
                  context_W: np.ndarray | None = None) -> GraspSearchResult:
    """Antipodal candidates on the cloud of ``bin_name``, checked against the bins by Drake.

    ``seed_mask`` (N,) restricts where grasps are seeded (the hybrid method's predicted
    region); the whole cloud is still used for collisions and scoring. ``closing_axis_W``
    (a horizontal direction) is the preferred closing axis: across the object's narrow
    side (:func:`narrow_axis`) or the detector's predicted rectangle; candidates pay
    ``axis_weight`` times the sine of their horizontal angle to it. A box or bottle squeezed
    across a diagonal has its far corners under the fingers, where one camera cannot see.
    ``object_centre_W`` stands in for the centre of mass in the lever-arm term (default: the
    middle of the cloud's footprint, :func:`footprint_centre`; a cloud that is only a part of
    the object, a detected region, needs the whole object's). ``context_W`` (M, 3) are further seen points, outside the searched cloud,
    that the open gripper must not touch on its approach (:func:`gripper_hits_points`): a
    cloud cropped to a detected region knows nothing of the object beyond it, where a finger
    coming down beside the region can land on the object's top instead of beside it.

    Choices made here, on top of the sampler:

    * Seeds are drawn only where the normal is not near vertical (``|n_z| <
      seed_max_normal_z``): a seed's normal becomes the closing axis, so an upward normal
      (the top face of an object on the floor) can only give a sideways approach with one
      finger under the object, which is never feasible in a bin.
    * Candidates whose pads reach less than ``min_pad_overlap`` below the highest point
      between the fingers are dropped: they close above the object (straight-down grasps on
      a flat box's top face whose fingertips end at that face caught nothing).
    * Straight-down candidates seeded on upward faces pay ``top_face_axis_weight`` instead of
      ``axis_weight`` for closing off the preferred axis: their antipodality is blind (the
      camera sees the top, not the faces the pads meet), and a diagonal across a box's top
      closes on two corners, a pivot: a thin box on edge (gelatin box, drop seed 4107) taken
      34 degrees off its narrow axis through its middle rather than along it 1.5 cm off it
      turned in the pads and fell out while carried.
    * Candidates with cloud points (or ``context_W`` points) just beyond an open fingertip, in
      that finger's footprint (``landing_depth``, :func:`fingers_land_on_points`), go after
      every other feasible one (:func:`feasible_first`), and the stopping rule does not count
      them: that finger comes down on the object, which is wider than the opening there,
      instead of beside it. A mustard bottle lying 8 mm from a wall (drop seed 6402) had every
      grasp across it blocked by the wall; the best left closed along its 19 cm length with
      the fingertips a few millimetres above its top, caught nothing, three picks in a row.
      They are kept as a last resort, not dropped: such a pick that closes on nothing can
      still nudge the object off the wall for the next (drop seed 6502, a mustard bottle with
      nothing else feasible).
    * Candidates whose pads reach less than ``min_grip_depth`` below the object's top
      between the fingers (:func:`grip_depth`) pay ``depth_weight`` per cm short.
    * Feasible candidates are re-ranked by the sampler's score minus ``com_weight`` times
      the horizontal lever arm (per cm) from the closing axis to the footprint's centre:
      gravity's torque about the closing axis turns a held object in the pads (the pads'
      point contacts resist little torsion) until it swings out while it is carried
      and minus ``level_weight * |x_G . z_W|`` (resting objects offer vertical faces; a
      tilted closing axis on them slips), and minus ``width_weight`` per cm that the free
      opening beside the object (fully open pad gap minus the object's width between the
      pads) falls short of ``width_margin``: a camera sees only part of the object, whose
      hidden side may be wider (a rounded bottle's box-shaped collision model, a box seen
      diagonally), and a grasp that needs nearly the whole opening then lands a finger on top.
    """
    s = settings or GraspSearchSettings()
    mask = np.abs(np.asarray(n_W)[:, 2]) < s.seed_max_normal_z
    if seed_mask is not None:
        mask &= np.asarray(seed_mask, dtype=bool)
    if mask.sum() < 10:  # nothing but flat faces seen: fall back to the given mask / all points
        mask = seed_mask
    obstacles = np.concatenate([bin_obstacle_boxes(b) for b in scenario.bins])
    n_seeds, n_top_seeds = seed_counts(len(p_W), s)
    # Upward-face seeds take their yaws from the preferred axis in both samplers: the first
    # one seeds them too when the cloud is nothing but flat faces (a thin box on edge seen
    # from above), and random yaws there closed on it across a diagonal, a pivot it fell from.
    yaw = None if closing_axis_W is None else float(np.arctan2(closing_axis_W[1], closing_axis_W[0]))
    common = dict(top_face_yaw=yaw, n_rotations=s.n_rotations, depths=s.depths, obstacles_W=obstacles,
                  max_grasps=s.max_grasps, approach_distance=scenario.gripper.pregrasp_distance,
                  top_down_weight=s.top_down_weight, obstacles_between_jaws=s.jaws_clear)
    grasps = sample_antipodal_grasps(p_W, n_W, gripper, rng, n_seeds=n_seeds,
                                     max_roll=np.deg2rad(s.max_roll_deg), seed_mask=mask, **common)
    # Upward faces give straight-down approaches with a horizontal closing axis; the first
    # of their yaws is the preferred axis, so a box or a lying bottle can be taken across
    # its narrow side even when its side faces are hidden from the camera.
    top = np.asarray(n_W)[:, 2] >= s.seed_max_normal_z
    if seed_mask is not None:
        top &= np.asarray(seed_mask, dtype=bool)
    if n_top_seeds > 0 and top.sum() >= 3:
        down = sample_antipodal_grasps(p_W, n_W, gripper, rng, n_seeds=n_top_seeds, seed_mask=top, **common)
        grasps = _merge(grasps, down, s.max_grasps)
    K = len(grasps)
    if K == 0:
        return GraspSearchResult(grasps, np.zeros(0, bool), np.zeros(0),
                                 f"no antipodal grasp on the cloud ({grasps.summary()})")
    # A single camera often sees only one face of the object between the jaws; the
    # sampler's width is then that face's thickness (millimetres) and its antipodality is
    # trivially high although nothing is known about the other jaw's contact. Such
    # one-sided candidates are dropped: every object here is thicker than ``min_width``.
    # The extent is taken over the whole closing region (the fingers' full length), so a
    # top face seen between the fingers counts even when the pads reach below it.
    centre_W = footprint_centre(p_W) if object_centre_W is None else np.asarray(object_centre_W, dtype=float)
    arm = lever_arm(grasps.X_WG, centre_W, gripper)
    rank_score = grasps.score - s.com_weight * arm / 0.01 \
        - s.level_weight * np.abs(grasps.X_WG[:, 2, 0]) \
        - s.width_weight * np.maximum(0.0, s.width_margin - (gripper.pad_gap() - grasps.width)) / 0.01
    depth_below_top = grip_depth(grasps.X_WG, p_W, gripper)
    rank_score = rank_score - s.depth_weight * np.maximum(0.0, s.min_grip_depth - depth_below_top) / 0.01
    # how much of the pads' length reaches below the highest point between the fingers
    pad_overlap = depth_below_top + gripper.contact_length / 2
    if closing_axis_W is not None:
        weight = np.where(grasps.top_face, s.top_face_axis_weight, s.axis_weight)
        rank_score = rank_score - weight * axis_misalignment(grasps.X_WG, closing_axis_W)
    candidates = np.flatnonzero((grasps.top_down >= s.min_top_down) & (pad_overlap >= s.min_pad_overlap))
    candidates = candidates[np.argsort(-rank_score[candidates], kind="stable")]
    feasible = np.zeros(K, dtype=bool)
    clearance = np.full(K, -np.inf)
    grasp_clearance = np.full(K, -np.inf)  # at the grasp pose alone (the planner's tightest IK)
    checked = np.zeros(K, dtype=bool)
    lands = np.zeros(K, dtype=bool)  # a fingertip comes down on the object: tried last
    seen = p_W if context_W is None or not len(context_W) else np.concatenate([p_W, context_W])
    reach = max(0.02, s.free_clearance + 0.005)
    wanted = K if s.max_feasible is None else max(1, int(s.max_feasible))
    # The checks run best ranked first, a few at a time, and stop once ``wanted`` passed
    # without landing on the object: the ranking does not depend on the checks, so those
    # ``wanted`` are the same as when every candidate is checked.
    step = max(4, min(wanted, 16))
    for start in range(0, len(candidates), step):
        idx = candidates[start:start + step]
        checked[idx] = True
        idx = idx[closing_extent(grasps.X_WG[idx], p_W, gripper) >= s.min_width]
        if context_W is not None and len(context_W) and len(idx):
            idx = idx[~gripper_hits_points(grasps.X_WG[idx], context_W, gripper,
                                           scenario.gripper.pregrasp_distance)]
        if len(idx):
            X = grasps.X_WG[idx]
            X_pre = X.copy()
            X_pre[:, :3, 3] -= scenario.gripper.pregrasp_distance * X[:, :3, 1]
            grasp_clearance[idx] = checker.clearance(X, max_distance=reach)
            clearance[idx] = np.minimum(grasp_clearance[idx], checker.clearance(X_pre, max_distance=reach))
            feasible[idx] = clearance[idx] >= s.clearance
            passed = idx[feasible[idx]]
            if s.landing_depth > 0 and len(passed):
                lands[passed] = fingers_land_on_points(grasps.X_WG[passed], seen, gripper, s.landing_depth)
        if (feasible & ~lands).sum() >= wanted:
            break
    clearance[~checked] = np.nan
    order = feasible_first(feasible, lands, rank_score)
    # The planner tries the first ``planner_tries`` best first; among them, a grasp the IK can
    # reach without its distance constraint goes before a nearly as good one beside a wall
    # (whose constrained solve costs up to ~40x more). Only those are reordered, so they stay
    # the same set as when every candidate is checked.
    n_good = int((feasible & ~lands).sum())
    top = order[: min(s.planner_tries, wanted, n_good or int(feasible.sum()))]
    near = grasp_clearance[top] < s.free_clearance
    order[: len(top)] = top[np.argsort(-(rank_score[top] - s.near_wall_weight * near), kind="stable")]
    grasps = _reorder(grasps, order)
    feasible, clearance, rank_score = feasible[order], clearance[order], rank_score[order]
    reason = ""
    if not feasible.any():
        reason = (f"all {K} antipodal grasps collide with the bins, approach from below, "
                  f"close above the object or hold only one visible face "
                  f"({grasps.summary()})")
    return GraspSearchResult(grasps, feasible, clearance, reason, rank_score)


def feasible_first(feasible: np.ndarray, lands: np.ndarray, rank_score: np.ndarray) -> np.ndarray:
    """The order the planner takes candidates in: the feasible ones best ranked first, those
    with a fingertip coming down on the object (``lands``) after every other feasible one,
    then the rest in their own order."""
    group = np.where(feasible, np.where(lands, 1, 0), 2)
    return np.lexsort((np.where(feasible, -rank_score, 0.0), group))


def seed_counts(n_points: int, s: GraspSearchSettings) -> tuple[int, int]:
    """(side seeds, upward-face seeds) for a cloud of ``n_points``: the same density of seeds
    on any cloud, so a search over a detected region (a part of the object) draws fewer than
    one over the whole bin, capped at the settings' maxima."""
    if s.seeds_per_point is None:
        return s.n_seeds, s.n_top_seeds
    n = int(np.clip(round(s.seeds_per_point * n_points), min(s.min_seeds, s.n_seeds), s.n_seeds))
    return n, int(round(s.n_top_seeds * n / s.n_seeds)) if s.n_seeds else 0


def grip_depth(X_WG: np.ndarray, p_W: np.ndarray, gripper: GripperSpec) -> np.ndarray:
    """(K,) how far (m, along the approach y_G) the middle of the contact pads lies below the
    highest cloud point between the open fingers; negative when the pads stop above it,
    -inf with nothing between them. A pinch on the top edge (a few millimetres) slips when
    the fingers close; a grip that reaches down the object's sides holds."""
    lo, hi = gripper.closing_region()
    P = points_in_G(X_WG, p_W)
    inside = np.all((P >= lo) & (P <= hi), axis=2)
    y_top = np.where(inside, P[..., 1], np.inf).min(axis=1)
    y_pad = gripper.finger_tip_y - gripper.contact_length / 2
    return y_pad - y_top


def narrow_axis(p_W: np.ndarray, min_elongation: float = 1.25) -> np.ndarray | None:
    """The horizontal direction across the narrow side of the cloud's footprint (the minor
    principal axis of its x-y spread), or None when the footprint is about round (a standing
    can: every direction is as good)."""
    xy = np.asarray(p_W, dtype=float)[:, :2]
    if len(xy) < 3:
        return None
    evals, evecs = np.linalg.eigh(np.cov(xy.T))
    if evals[0] <= 0 or np.sqrt(evals[1] / evals[0]) < min_elongation:
        return None
    return np.array([evecs[0, 0], evecs[1, 0], 0.0])


def footprint_centre(p_W: np.ndarray) -> np.ndarray:
    """(3,) a stand-in for the centre of mass of the object seen as ``p_W`` (N, 3): in x-y the
    middle of its footprint's oriented bounding box (half-way between the extreme points along
    each principal axis of the x-y spread), in z the points' mean (the lever arm ignores it).

    Not the points' mean: a camera that looks down at an angle sees the top face and the sides
    turned towards it, so the mean leans towards the camera. Over 48 settled whole-bin drops
    of the six objects (seeds 7100-7107) the mean of the bin's cloud lay 12 mm (median; 23 mm
    at the 90th percentile, 21 mm for the mustard bottle and the cracker box) from the true
    centre of mass horizontally, this middle 1.4 mm (2.8 mm)."""
    p = np.asarray(p_W, dtype=float)
    xy = p[:, :2]
    mean = xy.mean(axis=0)
    if len(p) < 3:
        return np.append(mean, p[:, 2].mean())
    _, axes = np.linalg.eigh(np.cov(xy.T))
    q = (xy - mean) @ axes
    return np.append(mean + axes @ ((q.min(axis=0) + q.max(axis=0)) / 2), p[:, 2].mean())


def axis_misalignment(X_WG: np.ndarray, axis_W: np.ndarray) -> np.ndarray:
    """(K,) |sin| of the angle between each candidate's closing axis x_G, projected on the
    horizontal plane, and the horizontal ``axis_W`` (direction sign ignored); 1 for a
    closing axis that is (nearly) vertical."""
    a = np.asarray(axis_W, dtype=float)[:2]
    a = a / np.linalg.norm(a)
    x = X_WG[:, :2, 0]
    norm = np.linalg.norm(x, axis=1)
    ok = norm > 0.3
    out = np.ones(len(X_WG))
    out[ok] = np.abs(x[ok, 0] * a[1] - x[ok, 1] * a[0]) / norm[ok]
    return out


def points_in_G(X_WG: np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """(K, N, 3) the points ``p_W`` (N, 3) in each candidate's gripper frame,
    p_G = R_WG^T (p_W - p_WG).

    One batched matrix product (rows p_W^T R_WG): ten times faster than the same contraction
    as an ``einsum`` (3.7 vs 0.3 ms for 100 candidates and 357 points, 22 vs 1.9 ms for 2000),
    and this runs on every candidate of every search (grip depth, closing extent, context)."""
    R, t = X_WG[:, :3, :3], X_WG[:, :3, 3]
    return np.matmul(np.asarray(p_W, dtype=float)[None], R) - np.einsum("kj,kji->ki", t, R)[:, None, :]


def gripper_hits_points(X_WG: np.ndarray, points_W: np.ndarray, gripper: GripperSpec,
                        approach_distance: float = 0.0) -> np.ndarray:
    """(K,) whether any of ``points_W`` lies inside the fully open gripper's palm or finger
    boxes at each candidate pose, swept back along -y_G over ``approach_distance`` (the
    straight approach from the pre-grasp pose), as the sampler tests its own cloud."""
    P = points_in_G(X_WG, points_W)
    hit = np.zeros(len(X_WG), dtype=bool)
    for lo, hi in gripper.swept_collision_boxes(approach_distance):
        hit |= np.all((P >= lo) & (P <= hi), axis=2).any(axis=1)
    return hit


def fingers_land_on_points(X_WG: np.ndarray, points_W: np.ndarray, gripper: GripperSpec,
                           depth: float) -> np.ndarray:
    """(K,) whether any of ``points_W`` lies within ``depth`` (m) beyond either fully open
    fingertip along the approach, inside that finger's footprint (its x_G and z_G extent).

    A finger beside the object has free space below its tip (the floor is cropped from the
    cloud); one with the object right under it comes down on the object, which then is
    wider than the opening at the fingers' height, and the jaws close on nothing or on an
    edge. The finger boxes themselves are already kept off the cloud; this looks past them."""
    P = points_in_G(X_WG, points_W)
    hit = np.zeros(len(X_WG), dtype=bool)
    for lo, hi in gripper.finger_boxes():
        lo, hi = lo.copy(), hi.copy()
        lo[1], hi[1] = gripper.finger_tip_y, gripper.finger_tip_y + depth
        hit |= np.all((P >= lo) & (P <= hi), axis=2).any(axis=1)
    return hit


def closing_extent(X_WG: np.ndarray, p_W: np.ndarray, gripper: GripperSpec) -> np.ndarray:
    """(K,) extent along the closing axis x_G of the cloud points inside each candidate's
    closing region (between the open fingers, over their whole length); 0 when empty."""
    lo, hi = gripper.closing_region()
    P = points_in_G(X_WG, p_W)
    inside = np.all((P >= lo) & (P <= hi), axis=2)
    x = P[..., 0]
    xmax = np.where(inside, x, -np.inf).max(axis=1)
    xmin = np.where(inside, x, np.inf).min(axis=1)
    return np.where(inside.any(axis=1), xmax - xmin, 0.0)


def lever_arm(X_WG: np.ndarray, centre_W: np.ndarray, gripper: GripperSpec) -> np.ndarray:
    """(K,) lever arm of gravity about each candidate's closing axis: the horizontal distance,
    across the axis, from the axis (through the middle of the contact pads) to ``centre_W``
    (3,), a stand-in for the centre of mass (:func:`footprint_centre`). Only the horizontal part
    matters for a vertical force, which also makes the measure blind to the centroid's
    height, biased upwards by a camera that sees mostly top faces."""
    y_pad = gripper.finger_tip_y - gripper.contact_length / 2
    c = X_WG[:, :3, 3] + y_pad * X_WG[:, :3, 1]
    d = np.asarray(centre_W, dtype=float) - c
    x = X_WG[:, :3, 0]
    across = np.cross(x, np.array([0.0, 0.0, 1.0]))
    norm = np.linalg.norm(across, axis=1)
    out = np.linalg.norm(d[:, :2], axis=1)  # vertical closing axis: any horizontal offset
    ok = norm > 1e-6
    out[ok] = np.abs(np.einsum("ki,ki->k", d[ok], across[ok])) / norm[ok]
    return out


_FIELDS = ("X_WG", "score", "antipodality", "top_down", "offcentre", "width", "n_contact",
           "seed_index", "roll", "depth", "top_face")


def _reorder(g: AntipodalGrasps, order: np.ndarray) -> AntipodalGrasps:
    return dataclasses.replace(g, **{f: getattr(g, f)[order] for f in _FIELDS})


def _merge(a: AntipodalGrasps, b: AntipodalGrasps, max_grasps: int) -> AntipodalGrasps:
    """The best ``max_grasps`` of two samplers' results, best first, with their counts summed."""
    merged = dataclasses.replace(a, **{f: np.concatenate([getattr(a, f), getattr(b, f)]) for f in _FIELDS},
                                 n_evaluated=a.n_evaluated + b.n_evaluated,
                                 rejected={k: a.rejected.get(k, 0) + b.rejected.get(k, 0)
                                           for k in set(a.rejected) | set(b.rejected)})
    return _reorder(merged, np.argsort(-merged.score, kind="stable")[:max_grasps])
