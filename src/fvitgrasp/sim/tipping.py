"""Tipping an object away from the bin wall it lies against, so that a grasp fits beside it.

A drop over the whole bin floor often leaves the object against a wall, its long side along
it. A two-finger grasp across its narrow side then needs one finger between the object and
the wall (a WSG finger is 12 mm thick, and the search keeps 6 mm from the bins): every
candidate collides with the bin, for either method. A person would tip the object over,
away from the wall; so does the episode (:func:`fvitgrasp.sim.episode.run_episode`) when
the search (or the planner) finds nothing and such a wall is the reason, and before a
re-pick of an object that such a wall blocks and that is too long to close on along the
wall (``TipSettings.repick_along_wall``): the grasps found beside it pinch edges, and one
already failed.

The move, from the look's sparse points of the object (no model of it):

- the *blocking wall* is the bin's inner wall nearest the object among those facing the
  footprint's narrow side (any wall for a round footprint) that leave no room beside it for
  a finger (``TipSettings.max_wall_gap``) or for the palm of a grasp across that side (half
  its length plus ``palm_clearance`` from the object's middle);
- the *pivot* is the object's bottom edge on the room side (the far side from that wall),
  along the wall, on the floor;
- the closed fingertips come down on the object's top a little inside that edge
  (``inset``), at the middle of the object along the wall or, by a corner, as far from the
  corner's other wall as the palm needs (``palm_clearance``), pressed ``press`` below the
  surface the camera saw there, and sweep along
  a circle about the pivot, staying vertical, through ``sweep_deg``: friction at the
  fingertips rolls the object over the pivot, away from the wall; then they rise.

A tall object (a bottle or a can standing, a box on its edge) topples past its balance
point well within the sweep and lands several centimetres from the wall. A box lying flat
(lower than it is wide) needs more than the fingertips' friction gives and mostly stays: the
episode then ends as it would have without the move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fvitgrasp.sim.scenario import BinSpec

__all__ = ["TipSettings", "TipMove", "blocking_wall", "tip_move"]


@dataclass(frozen=True)
class TipSettings:
    """``max_wall_gap`` (m): an object farther than this from every wall is not blocked by
    one (a finger plus the search's clearance fits: 12 + 6 mm, and some for the arm's
    tracking); ``inset`` (m): the fingertips' centre lands this far inside the room-side top
    edge; ``press_depths`` (m): how far below the seen surface the fingertips are commanded,
    one per tip tried in an episode (the camera sees the visual mesh, a few mm above the
    collision shape the fingers touch; a second tip presses harder); ``sweep_deg``: the
    angle swept about the pivot in ``n_steps`` straight steps; ``approach_height`` /
    ``lift_height`` (m): above the touch point before and after. ``repick_along_wall`` (m):
    after a pick that did not hold, a blocked object longer than this along the wall is
    tipped before the next pick (the pads' gap less 10 mm: nothing closes on it along the
    wall either, so the grasps found beside the wall pinch edges); a shorter one is picked
    again as it lies. ``palm_clearance`` (m): the palm, which lies along the wall, ends this far
    inside the walls across it (the press moves along the wall, on the object, for that), and
    a wall nearer than half the palm plus this to the middle of the object's narrow side
    blocks it (:func:`blocking_wall`)."""

    max_wall_gap: float = 0.025
    inset: float = 0.015
    press_depths: tuple = (0.010, 0.015)
    sweep_deg: float = 75.0
    n_steps: int = 6
    approach_height: float = 0.08
    lift_height: float = 0.10
    repick_along_wall: float = 0.105
    palm_clearance: float = 0.01

    def __post_init__(self) -> None:
        if not self.press_depths:
            raise ValueError("TipSettings.press_depths must name at least one depth")
        if not 0 < self.sweep_deg < 90:
            raise ValueError(f"TipSettings.sweep_deg must be in (0, 90), found {self.sweep_deg}")
        if self.n_steps < 1:
            raise ValueError(f"TipSettings.n_steps must be >= 1, found {self.n_steps}")


@dataclass
class TipMove:
    """One tip: the wall it tips away from, and the gripper poses X_WG of the move (fingers
    closed): above the touch point, just above it, the sweep (first: the press), the lift."""

    wall: str                 # e.g. "bin1's +x wall"
    gap: float                # m between the object and that wall, as seen
    direction_W: np.ndarray   # (3,) horizontal, away from the wall
    pivot_W: np.ndarray       # (3,) middle of the room-side bottom edge, on the floor
    height: float             # m, the seen top above the floor at the touch point
    along_wall: float         # m, the object's seen extent along the wall
    top_height: float         # m, the object's seen top above the floor
    press: float              # m below that top the fingertips are commanded
    poses: list               # X_WG (4, 4) in order

    def lands_within(self, opening: float) -> bool:
        """Whether the object, tipped over, would still have a side narrower than ``opening``
        (m): its height then lies along the floor beside its extent along the wall. A cracker
        box standing on its side (drop seed 5406) would not: tipped flat, 16 x 21 cm, nothing
        closes on it. Seen from above, a box leaning on the wall looks taller and longer than
        it is, so this is asked only where a grasp is still possible without the tip."""
        return min(self.top_height, self.along_wall) <= opening

    def describe(self) -> str:
        return (f"tipped away from {self.wall} ({self.gap * 1e3:.0f} mm from it; pressed {self.press * 1e3:.0f} mm "
                f"into its {self.height * 1e3:.0f} mm high top)")


def _walls(points_W: np.ndarray, spec: BinSpec) -> list[tuple[float, np.ndarray, str]]:
    """(gap, inward normal in world, name) for each of the bin's four inner walls."""
    X_WB = spec.X_WB()
    p_B = (np.asarray(points_W, dtype=float) - X_WB[:3, 3]) @ X_WB[:3, :3]
    hx, hy = spec.inner_size[0] / 2, spec.inner_size[1] / 2
    R = X_WB[:3, :3]
    return [(float(p_B[:, 0].min() + hx), R[:, 0], f"{spec.name}'s -x wall"),
            (float(hx - p_B[:, 0].max()), -R[:, 0], f"{spec.name}'s +x wall"),
            (float(p_B[:, 1].min() + hy), R[:, 1], f"{spec.name}'s -y wall"),
            (float(hy - p_B[:, 1].max()), -R[:, 1], f"{spec.name}'s +y wall")]


def blocking_wall(points_W: np.ndarray, spec: BinSpec, max_gap: float = TipSettings.max_wall_gap,
                  palm_reach: float = 0.0):
    """The wall that leaves no room for the gripper beside the object's narrow side:
    ``(gap, direction_W away from it, name)``, or None when every wall facing that side is
    far enough. A round footprint (a standing can) has no narrow side, so any wall counts.

    Far enough is ``max_gap`` (room for a finger) and, with ``palm_reach`` (m: how far the
    palm reaches along the closing axis from the grasp's middle, clearance included), room
    for the palm too: a grasp across the narrow side is centred on the object, so the palm
    ends ``palm_reach`` from the object's middle, ``palm_reach`` less half the object's seen
    width beyond its side. A soup can lying 41 mm from a wall (whole-bin seed 6804, after a
    first tip) had room for a finger beside it but not for the 14.6 cm palm across its 6.7 cm:
    every grasp across it touched the wall, and no tip was tried."""
    from fvitgrasp.sim.grasping import narrow_axis

    pts = np.asarray(points_W, dtype=float)
    if len(pts) < 3:
        return None
    axis = narrow_axis(pts)
    walls = [w for w in _walls(pts, spec) if axis is None or abs(float(w[1] @ axis)) > np.cos(np.radians(45))]

    def room_needed(normal_W: np.ndarray) -> float:
        across = pts @ normal_W
        return max(max_gap, palm_reach - 0.5 * float(across.max() - across.min()))

    walls = [w for w in walls if w[0] < room_needed(w[1])]
    return min(walls, key=lambda w: w[0]) if walls else None


def _press_along_wall(along: np.ndarray, spec: BinSpec, t: np.ndarray, gripper, s: TipSettings) -> float:
    """Where along the wall (the coordinate ``p . t``) the fingertips press: the middle of the
    object's extent along it, moved towards the bin's middle as far as needed for the palm,
    which lies along the wall (``gripper.body_size[0]``, 14.6 cm for the WSG 50), to end
    ``s.palm_clearance`` inside the bin's walls across that direction, but no further than
    ``s.inset`` from the object's end. A soup can lying along a wall by the bin's corner
    (drop seed 6507) was pressed at its middle, 7.3 cm from that corner's other wall, with
    the palm 7 mm into it: no arm pose reached the press, and nothing else could grasp it."""
    middle = 0.5 * float(along.min() + along.max())
    X_WB = spec.X_WB()
    axis = int(np.argmax(np.abs(X_WB[:3, :2].T @ t)))  # the bin's x or y axis along the wall
    centre = float(X_WB[:3, 3] @ t)
    room = spec.inner_size[axis] / 2 - gripper.body_size[0] / 2 - s.palm_clearance
    lo, hi = centre - room, centre + room            # where the palm's middle fits
    first, last = float(along.min()) + s.inset, float(along.max()) - s.inset
    if first > last:  # too short to stay inside its ends: its middle
        return middle
    return min(max(min(max(middle, lo), hi), first), last)


def _X_WG_at(tip_centre_W: np.ndarray, along_wall_W: np.ndarray, finger_tip_y: float) -> np.ndarray:
    """The gripper pointing straight down (approach +y_G = -z_W), closing axis along the
    wall, with the middle of its fingertips at ``tip_centre_W``."""
    y = np.array([0.0, 0.0, -1.0])
    R = np.column_stack([along_wall_W, y, np.cross(along_wall_W, y)])
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = tip_centre_W - finger_tip_y * y
    return X


def tip_move(points_W: np.ndarray, spec: BinSpec, settings: TipSettings | None = None,
             press: float | None = None, gripper=None, palm_blocks: bool = True) -> TipMove | None:
    """The tip away from :func:`blocking_wall`, or None when no wall blocks the object or
    the camera saw no top at the touch point. ``press`` defaults to the first of
    ``settings.press_depths``. ``palm_blocks=False``: only a wall without room for a finger
    blocks (not one without room for the palm)."""
    from fvitgrasp.geometry.gripper import WSG_50

    s = settings or TipSettings()
    gripper = gripper or WSG_50
    press = s.press_depths[0] if press is None else float(press)
    pts = np.asarray(points_W, dtype=float)
    palm_reach = gripper.body_size[0] / 2 + s.palm_clearance if palm_blocks else 0.0
    wall = blocking_wall(pts, spec, s.max_wall_gap, palm_reach)
    if wall is None:
        return None
    gap, d, name = wall
    d = np.array([d[0], d[1], 0.0]) / np.hypot(d[0], d[1])
    t = np.cross([0.0, 0.0, 1.0], d)
    floor_z = spec.floor_z_W()
    edge = float((pts @ d).max())
    under = pts[np.abs(pts @ d - (edge - s.inset)) < 0.006]
    if len(under) == 0:
        return None
    height = float(under[:, 2].max()) - floor_z
    along = pts @ t
    pivot = edge * d + _press_along_wall(along, spec, t, gripper, s) * t
    pivot[2] = floor_z
    up = np.array([0.0, 0.0, 1.0])
    r_d, r_z = -s.inset, height - press  # the fingertips' centre about the pivot: (along d, up)

    def at(rd: float, rz: float) -> np.ndarray:
        return _X_WG_at(pivot + rd * d + rz * up, t, gripper.finger_tip_y)

    poses = [at(r_d, r_z + s.approach_height), at(r_d, r_z + 0.01 + press)]
    for th in np.radians(np.linspace(0.0, s.sweep_deg, s.n_steps + 1)):
        rd, rz = r_d * np.cos(th) + r_z * np.sin(th), -r_d * np.sin(th) + r_z * np.cos(th)
        poses.append(at(rd, rz))
    poses.append(at(rd, rz + s.lift_height))
    return TipMove(name, gap, d, pivot, height, float(along.max() - along.min()),
                   float(pts[:, 2].max()) - floor_z, press, poses)
