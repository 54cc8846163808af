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
   steps 3-5 repeat on that new view, up to ``max_pick_attempts`` picks. Success (judged from
   the simulator's state, never used for control) is the object *resting inside the target
   bin* at the end.

Wall times of steps 2-4 are measured as the paper does and summed over the pick attempts;
``t_start_to_plan_s`` runs from the start of the station simulation to the first completed
plan. Failures end the episode with a reason in the record; they do not raise.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fvitgrasp.atomic import write_bytes_atomic
from fvitgrasp.sim.scenario import Scenario

METHODS = ("geometric",)


@dataclass
class EpisodeResult:
    """The record of one episode (one row of ``episodes.json``)."""

    object: str
    seed: int
    method: str
    success: bool
    reason: str
    t_perception_s: float = 0.0
    t_grasp_search_s: float = 0.0
    t_planning_s: float = 0.0
    t_start_to_plan_s: float = 0.0
    t_wall_s: float = 0.0
    sim_time_s: float = 0.0
    t_execution_wall_s: float = 0.0
    t_settle_wall_s: float = 0.0
    source_bin: str = ""
    target_bin: str = ""
    n_cloud_points: int = 0
    n_grasp_candidates: int = 0
    n_feasible_grasps: int = 0
    grasp_rank: int = -1
    n_attempts: int = 0
    n_ik_solves: int = 0
    grasp_score: float = float("nan")
    n_region_fallbacks: int = 0          # seeded searches that found nothing feasible -> whole cloud
    X_WO_final: list = field(default_factory=list)
    pictures: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not np.isfinite(v):
                d[k] = None
        return d


@dataclass
class EpisodeOptions:
    """What to record: pictures (PNG) and a Meshcat replay (HTML) into ``out_dir``."""

    out_dir: Path | None = None
    pictures: bool = False
    meshcat_html: bool = False
    warmup_time: float = 0.2
    max_plan_attempts: int = 8           # grasp candidates tried by the planner per pick
    max_pick_attempts: int = 3           # picks tried while the object is still in the source bin
    min_object_points: int = 30
    resting_speed: float = 0.05          # m/s: below this the object counts as resting (a can
                                         # may keep rolling slowly on a frictionless-rolling floor)
    max_extra_settle_time: float = 3.0   # s of extra simulation to let it come to rest
    region_search: object | None = None  # GraspSearchSettings for a narrowed (seed_mask) search,
                                         # e.g. fewer seeds in a detector's region; None = defaults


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


def _quiet_drake() -> None:
    logging.getLogger("drake").setLevel(logging.ERROR)


def run_episode(scenario: Scenario, method: str = "geometric", *, tools: EpisodeTools | None = None,
                options: EpisodeOptions | None = None, seed_mask_fn=None) -> EpisodeResult:
    """Run one episode of ``scenario`` and return its record (never raises for a failed pick).

    ``seed_mask_fn(observation) -> (N,) bool | None`` narrows where grasps are seeded (the
    hook for a learned method, see :mod:`fvitgrasp.sim.hybrid`); ``None`` is the geometric
    baseline. When a narrowed search finds no feasible grasp the whole cloud is searched
    as well (counted in ``n_region_fallbacks``, and its time is part of the grasp search).
    """
    from pydrake.systems.analysis import Simulator

    from fvitgrasp.sim import perception
    from fvitgrasp.sim.grasping import search_grasps
    from fvitgrasp.sim.station import build_station, settle_object

    if method not in METHODS and seed_mask_fn is None:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    _quiet_drake()
    opts = options or EpisodeOptions()
    t_episode = time.perf_counter()
    rec = EpisodeResult(scenario.object, scenario.seed, method, False, "")
    tools = tools or EpisodeTools(scenario)
    rng = np.random.default_rng([scenario.seed, 1])

    t0 = time.perf_counter()
    X_WO = settle_object(scenario)
    rec.t_settle_wall_s = time.perf_counter() - t0

    meshcat = None
    if opts.meshcat_html:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    station = build_station(scenario, X_WO, meshcat=meshcat, include_picture=opts.pictures)
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    if meshcat is not None:
        meshcat.StartRecording(set_visualizations_while_recording=False)
    plant = station.plant
    plant_ctx = plant.GetMyContextFromRoot(ctx)
    pictures: dict[str, str] = {}
    data: dict = {}  # what the pictures are drawn from: observation, grasps, frames

    def _is_resting() -> bool:
        v = plant.EvalBodySpatialVelocityInWorld(plant_ctx, station.handles.object_body)
        return bool(np.linalg.norm(v.translational()) < opts.resting_speed)

    def finish(reason: str = "") -> EpisodeResult:
        rec.sim_time_s = float(ctx.get_time())
        X_final = plant.EvalBodyPoseInWorld(plant_ctx, station.handles.object_body).GetAsMatrix4()
        rec.X_WO_final = np.round(X_final, 5).tolist()
        if not reason:
            resting = _is_resting()
            t_limit = ctx.get_time() + opts.max_extra_settle_time
            while not resting and ctx.get_time() < t_limit - 1e-9:  # e.g. a can still rolling
                sim.AdvanceTo(min(ctx.get_time() + 0.25, t_limit))
                resting = _is_resting()
            rec.sim_time_s = float(ctx.get_time())
            X_final = plant.EvalBodyPoseInWorld(plant_ctx, station.handles.object_body).GetAsMatrix4()
            rec.X_WO_final = np.round(X_final, 5).tolist()
            inside = object_in_bin(scenario, rec.target_bin, X_final)
            rec.success = bool(inside and resting)
            if not inside:
                where = next((b.name for b in scenario.bins if object_in_bin(scenario, b.name, X_final)), None)
                reason = (f"object ended in {where}, not in {rec.target_bin}" if where
                          else f"object ended outside both bins at {np.round(X_final[:3, 3], 3).tolist()}")
            elif not resting:
                reason = "object still moving at the end"
            if reason and rec.n_attempts > 1:
                reason = f"after {rec.n_attempts} pick attempts: {reason}"
        rec.reason = reason
        if meshcat is not None:
            meshcat.StopRecording()
            meshcat.PublishRecording()
            if opts.out_dir is not None:
                path = Path(opts.out_dir) / f"{scenario.object}_seed{scenario.seed}_meshcat.html"
                write_bytes_atomic(path, meshcat.StaticHtml())
                pictures["meshcat_html"] = path.name
        if opts.pictures and opts.out_dir is not None:
            pictures.update(_save_pictures(opts.out_dir, scenario, data))
        rec.pictures = dict(pictures)
        rec.t_wall_s = time.perf_counter() - t_episode
        return rec

    # --- the station simulation starts: everything up to the plan is timed from here ----
    t_start = time.perf_counter()
    sim.AdvanceTo(opts.warmup_time)
    rim = max(b.floor_height + b.inner_size[2] for b in scenario.bins)
    source, target = scenario.bins[0].name, scenario.bins[1].name
    home = np.asarray(scenario.iiwa_home, dtype=float)
    previous_plan = None

    for attempt in range(1, opts.max_pick_attempts + 1):
        rec.n_attempts = attempt
        if previous_plan is not None:  # a failed pick: back home (via above the target bin)
            q_now = plant.GetPositions(plant_ctx, station.handles.iiwa)
            traj, t_home = tools.planner.joint_path(
                [q_now, previous_plan.keyframes["preplace"], home], ctx.get_time())
            station.iiwa_source.UpdateTrajectory(traj)
            station.wsg_source.UpdateTrajectory(tools.planner.hold_open(ctx.get_time(), t_home))
            sim.AdvanceTo(t_home + 0.3)

        # look: the task state machine (first bin holds the object -> pick there, else the second)
        t0 = time.perf_counter()
        if attempt == 1:
            obs = perception.observe_bin(station, ctx, source)
            if len(obs.p_W) < opts.min_object_points:  # first bin empty: look into the second one
                obs = perception.observe_bin(station, ctx, target)
                source, target = target, source
            rec.source_bin, rec.target_bin = source, target
        else:
            obs = recheck  # the look that found the object still in the source bin
        rec.t_perception_s += time.perf_counter() - t0
        rec.n_cloud_points = int(len(obs.p_W))
        data["obs"] = obs
        if opts.pictures and attempt == 1:
            data["before"] = perception.render(station, ctx, scenario.picture_camera.name)[0]
        if len(obs.p_W) < opts.min_object_points:
            where = "either bin" if attempt == 1 else source
            return finish(_attempt_reason(attempt, f"no object seen in {where} ({len(obs.p_W)} points)"))

        t0 = time.perf_counter()
        seed_mask = seed_mask_fn(obs) if seed_mask_fn is not None else None
        found = search_grasps(obs.p_W, obs.n_W, scenario, source, rng, tools.checker, seed_mask=seed_mask,
                              settings=opts.region_search if seed_mask is not None else None)
        if seed_mask is not None and not found.feasible.any():
            # nothing feasible seeded in the narrowed region (e.g. only bin-colliding seeds
            # there): search the whole cloud, as the geometric method does
            rec.n_region_fallbacks += 1
            found = search_grasps(obs.p_W, obs.n_W, scenario, source, rng, tools.checker)
        rec.t_grasp_search_s += time.perf_counter() - t0
        rec.n_grasp_candidates = len(found.grasps)
        rec.n_feasible_grasps = int(found.feasible.sum())
        data["grasps"] = found
        if not found.feasible.any():
            if attempt == 1:
                rec.t_start_to_plan_s = time.perf_counter() - t_start
            return finish(_attempt_reason(attempt, found.reason))

        t0 = time.perf_counter()
        q_now = plant.GetPositions(plant_ctx, station.handles.iiwa)
        plan = None
        reasons = []
        for rank in found.order[: opts.max_plan_attempts]:
            X_WG = found.grasps.X_WG[rank]
            hang = X_WG[2, 3] - obs.p_W[:, 2].min()  # how far the object reaches below G
            lift_z = max(rim + hang + 0.06, X_WG[2, 3] + 0.1)
            candidate = tools.planner.plan_pick_and_place(X_WG, q_now, ctx.get_time(), source, target, lift_z)
            rec.n_ik_solves += candidate.n_ik_solves
            if candidate.success:
                plan, rec.grasp_rank = candidate, int(rank)
                rec.grasp_score = float(found.grasps.score[rank])
                break
            reasons.append(candidate.reason)
        rec.t_planning_s += time.perf_counter() - t0
        if attempt == 1:
            rec.t_start_to_plan_s = time.perf_counter() - t_start
        if plan is None:
            common = max(set(reasons), key=reasons.count)
            return finish(_attempt_reason(
                attempt, f"no feasible motion plan for {len(reasons)} grasp candidates (most often: {common})"))
        data["plan"] = plan
        data["X_WG"] = found.grasps.X_WG[rec.grasp_rank]

        # --- execute -----------------------------------------------------------------------
        t0 = time.perf_counter()
        station.iiwa_source.UpdateTrajectory(plan.q_traj)
        station.wsg_source.UpdateTrajectory(plan.wsg_traj)
        if opts.pictures:
            sim.AdvanceTo(plan.times["lift"])
            data["during"] = perception.render(station, ctx, scenario.picture_camera.name)[0]
        sim.AdvanceTo(plan.t_end + scenario.timings.final_settle_time)
        rec.t_execution_wall_s += time.perf_counter() - t0
        previous_plan = plan
        # look again with the source bin's camera (the arm is over the target bin now): an
        # object still seen there slipped out of the gripper and is picked again
        t0 = time.perf_counter()
        recheck = perception.observe_bin(station, ctx, source)
        rec.t_perception_s += time.perf_counter() - t0
        if len(recheck.p_W) < opts.min_object_points:
            break  # placed (finish() checks it rests in the target) or lost elsewhere
    if opts.pictures:
        data["after"] = perception.render(station, ctx, scenario.picture_camera.name)[0]
    return finish()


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
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes_atomic(path, buf.getvalue())


def _save_pictures(out_dir, scenario: Scenario, data: dict) -> dict:
    """Write camera RGB/depth, the cloud with the chosen grasp and the picture-camera frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    stem = f"{scenario.object}_seed{scenario.seed}"
    names: dict[str, str] = {}
    obs = data.get("obs")
    if obs is not None:
        _save_png(out / f"{stem}_rgb.png", obs.rgb)
        names["rgb"] = f"{stem}_rgb.png"
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        d = np.where(np.isfinite(obs.depth) & (obs.depth > 0), obs.depth, np.nan)
        im = ax.imshow(d, cmap="viridis")
        fig.colorbar(im, ax=ax, label="depth (m)")
        ax.set_title(f"{obs.camera_name} depth")
        ax.axis("off")
        _save_fig(out / f"{stem}_depth.png", fig)
        plt.close(fig)
        names["depth"] = f"{stem}_depth.png"
        if len(obs.p_W):
            names["cloud"] = _plot_cloud(out / f"{stem}_cloud_grasp.png", obs, data.get("X_WG"),
                                         data.get("grasps"))
    for key in ("before", "during", "after"):
        if key in data:
            _save_png(out / f"{stem}_{key}.png", data[key])
            names[key] = f"{stem}_{key}.png"
    return names


def _plot_cloud(path: Path, obs, X_WG, grasps) -> str:
    import matplotlib.pyplot as plt

    from fvitgrasp.geometry.gripper import WSG_50

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    p = obs.p_W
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
def summarize(records: list[dict]) -> dict:
    """``summary.json``: success rate overall and per object, time statistics."""
    n = len(records)
    summary: dict = {"n_episodes": n,
                     "success_rate": (sum(r["success"] for r in records) / n) if n else None}
    per_object: dict = {}
    for r in records:
        per_object.setdefault(r["object"], []).append(r["success"])
    summary["per_object"] = {k: {"n": len(v), "success_rate": sum(v) / len(v)} for k, v in sorted(per_object.items())}
    times = {}
    for key in ("t_perception_s", "t_grasp_search_s", "t_planning_s", "t_start_to_plan_s", "t_wall_s",
                "sim_time_s", "t_execution_wall_s"):
        vals = np.array([r[key] for r in records if r.get(key) is not None], dtype=float)
        if len(vals):
            times[key] = {"mean": float(vals.mean()), "median": float(np.median(vals)),
                          "p95": float(np.percentile(vals, 95)), "max": float(vals.max())}
    gp = np.array([r["t_grasp_search_s"] + r["t_planning_s"] for r in records], dtype=float)
    if len(gp):
        times["t_grasp_search_plus_planning_s"] = {
            "mean": float(gp.mean()), "median": float(np.median(gp)),
            "p95": float(np.percentile(gp, 95)), "max": float(gp.max())}
    summary["times"] = times
    failures: dict = {}
    for r in records:
        if not r["success"]:
            failures.setdefault(r["reason"].split(" (")[0], []).append(f"{r['object']}/seed{r['seed']}")
    summary["failures"] = failures
    return summary


def write_json(path: Path, obj) -> None:
    write_bytes_atomic(Path(path), json.dumps(obj, indent=2))
