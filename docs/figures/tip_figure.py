"""Draw one tip off a bin wall as the source bin's camera sees it (docs figure).

    FVITGRASP_DRAKE_MODELS=... python docs/figures/tip_figure.py 006_mustard_bottle 4901 out.png

The object of a whole-bin drop (``object``, ``seed``) is tipped as an episode tips it
(:func:`fvitgrasp.sim.tipping.tip_move` on the look's sparse points, planned by
``MotionPlanner.plan_through``); the camera's colour image is drawn before the move, halfway
through the sweep and after it, cropped about the object, with the blocking wall named.
"""

from __future__ import annotations

import argparse
import dataclasses

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("object")
    p.add_argument("seed", type=int)
    p.add_argument("out")
    args = p.parse_args()

    from pydrake.systems.analysis import Simulator

    from fvitgrasp.geometry.camera import invert_pose, project, transform_points
    from fvitgrasp.sim import perception
    from fvitgrasp.sim.episode import EpisodeTools
    from fvitgrasp.sim.scenario import Scenario
    from fvitgrasp.sim.station import build_station, settle_object
    from fvitgrasp.sim.tipping import tip_move

    sc = Scenario(args.object, args.seed)
    sc = dataclasses.replace(sc, drop=dataclasses.replace(sc.drop, distribution="whole-bin"))
    station = build_station(sc, settle_object(sc), include_picture=False)
    planner = EpisodeTools(sc).planner
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    sim.AdvanceTo(0.2)
    source = sc.bins[0].name
    view = perception.look(station, ctx, source)
    points = perception.object_points(view)
    move = tip_move(points, sc.bin(source))
    if move is None:
        raise SystemExit(f"{args.object} seed {args.seed}: no wall blocks the object, nothing to tip")
    q = station.plant.GetPositions(station.plant.GetMyContextFromRoot(ctx), station.handles.iiwa)
    plan = planner.plan_through(move.poses, q, ctx.get_time())
    if not plan.success:
        raise SystemExit(f"the tip does not plan: {plan.reason}")
    station.iiwa_source.UpdateTrajectory(plan.q_traj)
    station.wsg_source.UpdateTrajectory(plan.wsg_traj)
    halfway = f"p{2 + (len(move.poses) - 3) // 2}"
    frames = [("before", view.rgb)]
    sim.AdvanceTo(plan.times[halfway])
    frames.append(("halfway through the sweep", perception.look(station, ctx, source).rgb))
    sim.AdvanceTo(plan.t_end + sc.timings.final_settle_time)
    frames.append(("after: looked at again", perception.look(station, ctx, source).rgb))

    uv = project(transform_points(invert_pose(view.X_WC), points), view.intrinsics)
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    pad = 90
    H, W = view.rgb.shape[:2]
    box = (max(int(u0) - pad, 0), min(int(u1) + pad, W), max(int(v0) - pad, 0), min(int(v1) + pad, H))
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    for ax, (title, rgb) in zip(axes, frames):
        ax.imshow(np.asarray(rgb)[box[2]:box[3], box[0]:box[1]])
        ax.set_title(title)
        ax.axis("off")
    fig.suptitle(f"{args.object}, drop seed {args.seed}: {move.describe()}", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
