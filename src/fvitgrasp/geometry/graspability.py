"""Can a two-finger gripper grasp this resting object at all? Decided from its points alone.

An object resting on a floor can only be closed on across a horizontal direction (a finger
cannot pass under it), so it is out of reach of a parallel gripper when its *narrowest
horizontal width* -- the smallest extent of its points projected on any horizontal
direction (the minimum caliper width of their footprint) -- exceeds the gripper's opening.
That is the case of a large box lying flat (its thin side against the floor, both sides
it shows from above wider than the opening). A box on its side or on end shows a narrow
horizontal width and is graspable.

A camera sees the object's top and some sides, so the footprint of the seen points can
only understate the true one: the test never calls a graspable object ungraspable because
of what is hidden.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Graspability", "assess_graspability", "horizontal_widths"]


@dataclass(frozen=True)
class Graspability:
    """The verdict and the measured extents (metres)."""

    graspable: bool
    min_width: float          # narrowest horizontal width of the footprint
    max_width: float          # its width across that direction
    height: float             # vertical extent of the seen points above the floor
    opening: float            # the gripper's free opening it was compared with

    @property
    def reason(self) -> str:
        if self.graspable:
            return ""
        return (f"ungraspable: every horizontal width of the object is wider than the gripper opens "
                f"(narrowest {self.min_width:.3f} m x {self.max_width:.3f} m > {self.opening:.3f} m "
                f"opening; {self.height:.3f} m high, its thin side against the floor)")


def horizontal_widths(p_W: np.ndarray, n_directions: int = 180) -> tuple[float, float, float]:
    """``(min_width, width_across, angle)`` of the points' horizontal footprint: the smallest
    extent over ``n_directions`` horizontal directions in [0, 180) degrees, the extent
    perpendicular to it, and that direction (radians)."""
    p = np.asarray(p_W, dtype=float)
    if p.ndim != 2 or p.shape[1] < 2 or len(p) == 0:
        raise ValueError(f"p_W must be (N, 3) with N >= 1 points, found shape {p.shape}")
    angles = np.linspace(0.0, np.pi, n_directions, endpoint=False)
    d = np.column_stack([np.cos(angles), np.sin(angles)])          # (D, 2)
    proj = p[:, :2] @ d.T                                           # (N, D)
    widths = proj.max(axis=0) - proj.min(axis=0)
    k = int(np.argmin(widths))
    across = (k + n_directions // 2) % n_directions
    return float(widths[k]), float(widths[across]), float(angles[k])


def assess_graspability(p_W: np.ndarray, opening: float, floor_z: float,
                        n_directions: int = 180) -> Graspability:
    """Whether a gripper that opens ``opening`` (m, free gap between the pads) can close
    across the resting object whose points are ``p_W`` (world, z up; the floor at
    ``floor_z``)."""
    if not (np.isfinite(opening) and opening > 0):
        raise ValueError(f"opening must be a positive number of metres, found {opening}")
    min_w, max_w, _ = horizontal_widths(p_W, n_directions)
    height = float(np.max(np.asarray(p_W)[:, 2]) - floor_z)
    return Graspability(min_w <= opening, min_w, max_w, height, float(opening))
