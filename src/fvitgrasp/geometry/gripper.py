"""The one description of the parallel-jaw gripper that grasp search reasons about.

Gripper frame G is the frame of the WSG 50 ``body`` link (what Drake's ``plant.GetFrameByName
("body")`` returns), so a pose ``X_WG`` from grasp search is directly the pose to give that
frame in inverse kinematics:

- ``+y_G``: the approach direction; the fingers stick out of the palm along ``+y_G``.
- ``x_G``: the closing axis; the left finger sits at ``-x_G``, the right one at ``+x_G``, and
  they move symmetrically along it.
- ``z_G = x_G x y_G``: across the fingers' width.

All lengths are metres in G, axis-aligned boxes are ``(2, 3)`` arrays ``[lo, hi]``.
``opening`` always means the WSG's own width coordinate, ``q_right - q_left`` of its two
prismatic joints (what the Schunk WSG position controller commands), from 0 (closed) to
``max_opening``. The free distance between the finger boxes' inner faces is ``gap(opening)``.

Nothing else in the package holds a gripper dimension: the sampler, the planner and the
drawings read them from a ``GripperSpec``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GripperSpec", "WSG_50"]


@dataclass(frozen=True)
class GripperSpec:
    """Dimensions of a symmetric parallel-jaw gripper with box fingers, in its frame G.

    Fields
    - ``name``: for messages and reports.
    - ``max_opening``: largest joint width ``q_right - q_left`` (m).
    - ``finger_size``: (x, y, z) size of one finger's collision box (m).
    - ``finger_center_y``: y_G of the finger boxes' centres (m).
    - ``finger_center_x_closed``: |x_G| of the finger boxes' centres at opening 0 (m).
    - ``body_size``, ``body_center``: the palm (body) collision box in G (m).
    - ``pad_protrusion``: how far the contact pads at the finger tips stand proud of the
      finger boxes' inner faces (m); 0 for flat fingers.
    - ``contact_length``: length along y_G, measured back from the finger tip, of the part
      of each finger that touches the object (the pads) (m).
    """

    name: str
    max_opening: float
    finger_size: tuple[float, float, float]
    finger_center_y: float
    finger_center_x_closed: float
    body_size: tuple[float, float, float]
    body_center: tuple[float, float, float]
    pad_protrusion: float
    contact_length: float

    def __post_init__(self) -> None:
        for name in ("finger_size", "body_size", "body_center"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"GripperSpec.{name} must have 3 entries (x, y, z), found {getattr(self, name)!r}")
        if self.max_opening <= 0:
            raise ValueError(f"GripperSpec.max_opening must be positive, found {self.max_opening!r}")
        if min(self.finger_size) <= 0 or min(self.body_size) <= 0:
            raise ValueError(f"GripperSpec box sizes must be positive, found {self.finger_size!r}, {self.body_size!r}")
        if self.finger_center_x_closed < self.finger_size[0] / 2:
            raise ValueError("GripperSpec: the closed fingers would overlap (finger_center_x_closed < finger width / 2)")
        if not (0 < self.contact_length <= self.finger_size[1]):
            raise ValueError(f"GripperSpec.contact_length must be in (0, finger length], found {self.contact_length!r}")
        if not (0 <= 2 * self.pad_protrusion < self.gap(0.0) + 1e-12):
            raise ValueError("GripperSpec.pad_protrusion must be >= 0 and leave the closed pads apart")

    # -- scalar geometry -------------------------------------------------------------------
    @property
    def finger_tip_y(self) -> float:
        """y_G of the finger tips (the leading end when approaching along +y_G)."""
        return self.finger_center_y + self.finger_size[1] / 2

    @property
    def finger_base_y(self) -> float:
        """y_G where the fingers leave the palm."""
        return self.finger_center_y - self.finger_size[1] / 2

    @property
    def max_gap(self) -> float:
        """Distance between the finger boxes' inner faces when fully open."""
        return self.gap(self.max_opening)

    def _check_opening(self, opening: float | None) -> float:
        opening = self.max_opening if opening is None else float(opening)
        if not (0.0 <= opening <= self.max_opening + 1e-12):
            raise ValueError(f"{self.name}: opening must be in [0, {self.max_opening}], found {opening}")
        return opening

    def gap(self, opening: float | None = None) -> float:
        """Distance between the finger boxes' inner faces at joint width ``opening``
        (default: fully open)."""
        opening = self.max_opening if opening is None else float(opening)
        return 2.0 * (self.finger_center_x_closed - self.finger_size[0] / 2) + opening

    def pad_gap(self, opening: float | None = None) -> float:
        """Distance between the contact pads' surfaces at joint width ``opening``."""
        return self.gap(opening) - 2.0 * self.pad_protrusion

    def opening_for_width(self, width: float) -> float:
        """Joint width at which the pads just touch an object ``width`` thick (may fall
        outside [0, max_opening]: then the gripper cannot hold that width)."""
        return float(width) - self.pad_gap(0.0)

    # -- boxes in G --------------------------------------------------------------------------
    def palm_box(self) -> np.ndarray:
        """The palm (body) collision box ``[lo, hi]`` in G."""
        c, s = np.asarray(self.body_center, float), np.asarray(self.body_size, float)
        return np.stack([c - s / 2, c + s / 2])

    def finger_boxes(self, opening: float | None = None) -> np.ndarray:
        """The two finger collision boxes at joint width ``opening`` (default fully open),
        as a (2, 2, 3) array: ``[left (-x_G), right (+x_G)]``, each ``[lo, hi]``."""
        opening = self._check_opening(opening)
        fx, fy, fz = self.finger_size
        x_c = self.finger_center_x_closed + opening / 2
        y_lo, y_hi = self.finger_base_y, self.finger_tip_y
        left = [[-x_c - fx / 2, y_lo, -fz / 2], [-x_c + fx / 2, y_hi, fz / 2]]
        right = [[x_c - fx / 2, y_lo, -fz / 2], [x_c + fx / 2, y_hi, fz / 2]]
        return np.array([left, right], dtype=float)

    def closing_region(self, opening: float | None = None) -> np.ndarray:
        """The box swept by the fingers' inner faces as they close from ``opening`` (default
        fully open): between the inner faces in x, along the whole finger in y, the finger
        width in z. Anything the jaws can squeeze lies in it."""
        opening = self._check_opening(opening)
        half = self.gap(opening) / 2
        fz = self.finger_size[2]
        return np.array([[-half, self.finger_base_y, -fz / 2], [half, self.finger_tip_y, fz / 2]])

    def contact_region(self, opening: float | None = None) -> np.ndarray:
        """The part of the closing region in front of the contact pads (the last
        ``contact_length`` of the fingers): what the jaws actually touch when they close."""
        box = self.closing_region(opening)
        box[0, 1] = self.finger_tip_y - self.contact_length
        return box

    def collision_boxes(self, opening: float | None = None) -> np.ndarray:
        """Palm and both fingers as one (3, 2, 3) array ``[palm, left, right]`` in G."""
        return np.concatenate([self.palm_box()[None], self.finger_boxes(opening)], axis=0)

    def swept_collision_boxes(self, approach_distance: float) -> np.ndarray:
        """:meth:`collision_boxes` fully open, each swept back along -y_G over
        ``approach_distance``: a box translated along its own y axis sweeps exactly a longer
        box, so these cover the whole straight approach from the pre-grasp pose."""
        boxes = self.collision_boxes()
        boxes[:, 0, 1] -= approach_distance
        return boxes


#: Drake's Schunk WSG 50 with finger tips,
#: ``drake_models/wsg_50_description/sdf/schunk_wsg_50_with_tip.sdf``, expressed in the
#: ``body`` link frame: the body link sits at y = -0.049133 in the model frame and the
#: fingers at y = 0.028, so the finger boxes (0.012 x 0.082 x 0.02) are centred at
#: y_G = 0.077133 and x_G = +-0.0115 when closed; each prismatic joint travels 0.055, so
#: the width runs to 0.11. The palm box is 0.146 x 0.0725 x 0.05 at the body origin. The tip
#: pads are 1 mm spheres at x = -0.008 (inwards), y = 0.021..0.041 in the finger frame: they
#: stand 0.009 - 0.006 = 0.003 proud of the box face over the last 0.021 of the finger.
#: ``tests/geometry/test_gripper.py`` re-reads these numbers from the SDF.
WSG_50 = GripperSpec(
    name="Schunk WSG 50 (with tips)",
    max_opening=0.11,
    finger_size=(0.012, 0.082, 0.02),
    finger_center_y=0.077133,
    finger_center_x_closed=0.0115,
    body_size=(0.146, 0.0725, 0.05),
    body_center=(0.0, 0.0, 0.0),
    pad_protrusion=0.003,
    contact_length=0.021,
)
