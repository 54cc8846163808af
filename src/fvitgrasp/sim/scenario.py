"""The scenario: everything that defines one simulated bin-picking setup, as typed dataclasses.

A :class:`Scenario` names the object, the seed of its random drop, the bins, the cameras
(pose by look-at, 640x480 pinhole intrinsics), the gripper command settings, the timings of
the pick-and-place and the simulation time step. It reads and writes YAML
(:meth:`Scenario.from_yaml`, :meth:`Scenario.to_yaml`); unknown or missing keys fail with
the file and the key path (``cameras[1].fov_y_deg``), the expected and the found.

Builders in :mod:`fvitgrasp.sim.station` are pure functions of a scenario. Poses are given
in the world frame W (z up, robot base at the origin): a bin's frame B is its bottom centre
(Drake's ``bin2.sdf`` convention), a camera's frame C is Drake's (x right, y down, z forward).
This module needs only numpy and pyyaml.
"""

from __future__ import annotations

import dataclasses
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from fvitgrasp.atomic import write_bytes_atomic
from fvitgrasp.sim.models import get_object


class ScenarioError(ValueError):
    """A scenario file or dict that does not match the dataclasses (names the key path)."""


@dataclass
class Pose:
    """A rigid pose: translation ``xyz`` (m) and roll-pitch-yaw ``rpy_deg`` (degrees, Drake's
    ``RollPitchYaw`` convention, i.e. R = Rz(yaw) Ry(pitch) Rx(roll))."""

    xyz: list[float]
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def matrix(self) -> np.ndarray:
        """The pose as a 4x4 homogeneous matrix."""
        r, p, y = np.deg2rad(np.asarray(self.rpy_deg, dtype=float))
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        X = np.eye(4)
        X[:3, :3] = Rz @ Ry @ Rx
        X[:3, 3] = np.asarray(self.xyz, dtype=float)
        return X


@dataclass
class BinSpec:
    """One bin (Drake's ``manipulation_station/bin2.sdf``) placed at ``pose`` (X_WB, B = bottom
    centre). ``inner_size`` is the free interior (x, y, z) of that model in its own frame and
    ``floor_height`` the top of its floor above B; perception crops and success checks use them."""

    name: str
    pose: Pose
    inner_size: list[float] = field(default_factory=lambda: [0.39, 0.53, 0.21])
    floor_height: float = 0.015

    def X_WB(self) -> np.ndarray:
        return self.pose.matrix()

    def floor_z_W(self) -> float:
        """World height of the top of the bin's floor, where a resting object stands."""
        return float(self.X_WB()[2, 3] + self.floor_height)

    def rim_z_W(self) -> float:
        """World height of the top of the bin's walls."""
        return self.floor_z_W() + float(self.inner_size[2])


@dataclass
class CameraSpec:
    """An RGB-D camera looking from ``position`` at ``target`` (world frame), 640x480 by default.

    ``fov_y_deg`` is the vertical field of view; focal lengths follow from it (square pixels,
    principal point at the image centre). ``depth_range`` is the valid depth interval (m).
    ``bin`` names the bin this camera watches (empty for a picture-only camera).
    """

    name: str
    position: list[float]
    target: list[float]
    bin: str = ""
    width: int = 640
    height: int = 480
    fov_y_deg: float = 45.0
    depth_range: list[float] = field(default_factory=lambda: [0.1, 2.0])

    def __post_init__(self) -> None:
        where = f"cameras[{self.name!r}]"
        for key in ("width", "height"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 16:
                raise ScenarioError(f"{where}.{key} must be an integer >= 16 pixels, found {value!r}")
        if not (np.isfinite(self.fov_y_deg) and 1.0 <= self.fov_y_deg <= 170.0):
            raise ScenarioError(f"{where}.fov_y_deg must be in [1, 170] degrees, found {self.fov_y_deg}")
        rng = list(self.depth_range)
        if len(rng) != 2 or not all(np.isfinite(rng)) or not (0 < rng[0] < rng[1]):
            raise ScenarioError(f"{where}.depth_range must be [near, far] with 0 < near < far (m), found {rng}")
        for key in ("position", "target"):
            v = getattr(self, key)
            if len(v) != 3 or not np.all(np.isfinite(v)):
                raise ScenarioError(f"{where}.{key} must be 3 finite numbers (m), found {v}")
        if np.allclose(self.position, self.target):
            raise ScenarioError(f"{where}: position and target coincide, the camera looks nowhere")

    def X_WC(self) -> np.ndarray:
        """Camera pose in world, Drake camera frame: z along the view ray, x right, y down."""
        p = np.asarray(self.position, dtype=float)
        z = np.asarray(self.target, dtype=float) - p
        z /= np.linalg.norm(z)
        up = np.array([0.0, 0.0, 1.0])
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-6:  # looking straight down: pick world x as image "up"
            x = np.cross(z, np.array([1.0, 0.0, 0.0]))
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        X = np.eye(4)
        X[:3, :3] = np.column_stack([x, y, z])
        X[:3, 3] = p
        return X

    def focal_length(self) -> float:
        return 0.5 * self.height / np.tan(0.5 * np.deg2rad(self.fov_y_deg))


DROP_DISTRIBUTIONS = ("centre", "whole-bin")
CONTACT_MODELS = ("point", "hydroelastic", "hydroelastic_with_fallback")  # MultibodyPlantConfig's names
CONTACT_APPROXIMATIONS = ("", "tamsi", "sap", "similar", "lagged")


@dataclass
class DropSpec:
    """Random drop of the object above the first bin, then ``settle_time`` seconds of
    simulation so it comes to rest. The rotation is uniformly random; the object's lowest
    point starts ``height`` above the floor (the centre sits ``half_extent`` higher).

    ``distribution`` says where the centre starts, in the bin's frame:

    - ``"centre"``: within ``xy_range`` (m, +-) of the bin centre (the first release's drops,
      kept so that figures measured on them can be remade);
    - ``"whole-bin"``: uniform over every position at which the rotated object's footprint
      (its collision box turned by the drawn rotation) fits inside the bin's interior with
      ``wall_clearance`` (m) to spare, so objects land against walls and in corners as well.

    The drop is over when the object is calm: speed below ``rest_speed`` (m/s) and spin below
    ``rest_spin`` (rad/s) at three samples 0.1 s apart, the last at ``settle_time`` or later,
    up to ``max_settle_time`` (s). An object still rocking on an edge at ``settle_time``
    would otherwise start the station mid-fall (it starts at rest in the pose the drop ended
    in): a soup can that toppled 0.3 s later (whole-bin drop seed 6708) was seen where it
    then no longer was, and three picks closed on the floor beside it.
    """

    height: float = 0.15
    xy_range: float = 0.06
    settle_time: float = 1.5
    distribution: str = "centre"
    wall_clearance: float = 0.005
    rest_speed: float = 0.05
    rest_spin: float = 1.0
    max_settle_time: float = 5.0

    def __post_init__(self) -> None:
        if self.distribution not in DROP_DISTRIBUTIONS:
            raise ScenarioError(f"drop.distribution must be one of {DROP_DISTRIBUTIONS}, "
                                f"found {self.distribution!r}")
        for name in ("height", "xy_range", "wall_clearance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ScenarioError(f"drop.{name} must be a finite number >= 0 m, found {value}")
        if not (np.isfinite(self.settle_time) and self.settle_time > 0):
            raise ScenarioError(f"drop.settle_time must be > 0 s, found {self.settle_time}")
        if not (np.isfinite(self.max_settle_time) and self.max_settle_time >= self.settle_time):
            raise ScenarioError(f"drop.max_settle_time must be >= drop.settle_time ({self.settle_time} s), "
                                f"found {self.max_settle_time}")
        for name in ("rest_speed", "rest_spin"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ScenarioError(f"drop.{name} must be a finite number > 0, found {value}")


@dataclass
class GripperSettings:
    """WSG 50 command settings: open width (m, at most 0.11, the WSG 50 joint limits), force
    limit (N, the WSG 50's rated maximum grip force is 80) of the position controller, and
    how far (m) the pre-grasp pose backs off along the approach axis.

    ``grip_command`` is the width (m) commanded while holding. Drake's
    ``SchunkWsgPositionController`` squeezes with ``kp_command x (commanded - actual width)``
    (kp_command = 200 N/m), saturated at ``force_limit``; commanding width 0 would squeeze a
    4 cm object with only 8 N. Commanding -0.4 m makes the squeeze saturate at the force
    limit for any object, as the real WSG's force-controlled grasp command does."""

    name: str = "wsg_50"
    open_width: float = 0.11
    force_limit: float = 40.0
    pregrasp_distance: float = 0.10
    grip_command: float = -0.4

    def __post_init__(self) -> None:
        if not (np.isfinite(self.open_width) and 0 < self.open_width <= 0.11):
            raise ScenarioError(f"gripper.open_width must be in (0, 0.11] m (the WSG 50's stroke), "
                                f"found {self.open_width}")
        if not (np.isfinite(self.force_limit) and self.force_limit > 0):
            raise ScenarioError(f"gripper.force_limit must be > 0 N, found {self.force_limit}")
        if not (np.isfinite(self.pregrasp_distance) and self.pregrasp_distance >= 0):
            raise ScenarioError(f"gripper.pregrasp_distance must be >= 0 m, found {self.pregrasp_distance}")
        if not np.isfinite(self.grip_command):
            raise ScenarioError(f"gripper.grip_command must be a finite width (m), found {self.grip_command}")


@dataclass
class Timings:
    """Durations (s, simulated) of the scheduled motion and the speed limit of the plan."""

    close_time: float = 0.6
    squeeze_time: float = 0.3
    open_time: float = 0.5
    lift_height: float = 0.25
    place_clearance: float = 0.03
    max_joint_speed_fraction: float = 0.5
    # while the object is held (to the lift, across, down to the place): the peak of a swing
    # across at 0.5 turned a mustard bottle held 2 cm off its middle out of the pads (drop
    # seed 5100, both methods); simulated time only, the measured clock is not affected
    carry_speed_fraction: float = 0.3
    min_segment_time: float = 0.6
    final_settle_time: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0):
                raise ScenarioError(f"timings.{f.name} must be a finite number >= 0, found {value}")
        for name in ("max_joint_speed_fraction", "carry_speed_fraction"):
            if not 0 < getattr(self, name) <= 1:
                raise ScenarioError(f"timings.{name} must be in (0, 1], found {getattr(self, name)}")


@dataclass
class Scenario:
    """One bin-picking setup. ``object`` and ``seed`` are required; the rest has defaults."""

    object: str
    seed: int
    time_step: float = 0.001
    contact_model: str = "point"
    discrete_contact_approximation: str = "sap"
    iiwa_home: list[float] = field(default_factory=lambda: [0.0, -0.3, 0.0, -1.9, 0.0, 1.2, 0.0])
    bins: list[BinSpec] = field(default_factory=lambda: [
        BinSpec("bin1", Pose([0.58, 0.0, 0.0], [0.0, 0.0, 0.0])),
        BinSpec("bin2", Pose([0.0, -0.58, 0.0], [0.0, 0.0, -90.0])),
    ])
    cameras: list[CameraSpec] = field(default_factory=lambda: [
        CameraSpec("camera1", [0.9, 0.0, 0.85], [0.58, 0.0, 0.03], bin="bin1", fov_y_deg=42.0),
        CameraSpec("camera2", [0.0, -0.9, 0.85], [0.0, -0.58, 0.03], bin="bin2", fov_y_deg=42.0),
    ])
    picture_camera: CameraSpec | None = field(default_factory=lambda: CameraSpec(
        "picture", [1.55, -1.55, 1.45], [0.28, -0.28, 0.3], fov_y_deg=40.0))
    drop: DropSpec = field(default_factory=DropSpec)
    gripper: GripperSettings = field(default_factory=GripperSettings)
    timings: Timings = field(default_factory=Timings)

    def __post_init__(self) -> None:
        get_object(self.object)  # unknown names list the known ones
        if not (np.isfinite(self.time_step) and 0 < self.time_step <= 0.01):
            raise ScenarioError(f"time_step must be in (0, 0.01] s, found {self.time_step}")
        if self.contact_model not in CONTACT_MODELS:
            raise ScenarioError(f"contact_model must be one of {CONTACT_MODELS}, found {self.contact_model!r}")
        if self.discrete_contact_approximation not in CONTACT_APPROXIMATIONS:
            raise ScenarioError(f"discrete_contact_approximation must be one of {CONTACT_APPROXIMATIONS}, "
                                f"found {self.discrete_contact_approximation!r}")
        if len(self.iiwa_home) != 7:
            raise ScenarioError(f"iiwa_home needs 7 joint angles, found {len(self.iiwa_home)}")
        if len(self.bins) != 2:
            raise ScenarioError(f"bins: expected 2 bins (source, target), found {len(self.bins)}")
        names = {b.name for b in self.bins}
        for cam in self.cameras:
            if cam.bin and cam.bin not in names:
                raise ScenarioError(
                    f"cameras: camera {cam.name!r} watches unknown bin {cam.bin!r}; bins: {sorted(names)}"
                )

    def bin(self, name: str) -> BinSpec:
        for b in self.bins:
            if b.name == name:
                return b
        raise KeyError(f"no bin {name!r}; bins: {[b.name for b in self.bins]}")

    def camera_for_bin(self, bin_name: str) -> CameraSpec:
        for cam in self.cameras:
            if cam.bin == bin_name:
                return cam
        raise KeyError(f"no camera watches bin {bin_name!r}")

    # ---------------------------------------------------------------- YAML
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "scenario") -> "Scenario":
        """Build from a plain dict; errors name ``source`` and the key path."""
        return _from_plain(cls, data, source)

    def to_yaml(self, path: str | os.PathLike | None = None) -> str:
        """The scenario as YAML text; written atomically to ``path`` when given."""
        text = yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)
        if path is not None:
            write_bytes_atomic(path, text)
        return text

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "Scenario":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"scenario file not found: {path}")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
        return cls.from_dict(data, source=str(path))



def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _from_plain(tp, value, where: str):
    """Convert a plain YAML value to type ``tp`` (dataclass, list[...], Optional, scalars)."""
    origin = typing.get_origin(tp)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _from_plain(args[0], value, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: expected a mapping for {tp.__name__}, found {type(value).__name__}")
        hints = typing.get_type_hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp)}
        unknown = sorted(set(value) - set(fields))
        if unknown:
            raise ScenarioError(
                f"{where}: unknown key {unknown[0]!r} for {tp.__name__}; expected one of {sorted(fields)}"
            )
        kwargs = {}
        for name, f in fields.items():
            if name in value:
                kwargs[name] = _from_plain(hints[name], value[name], f"{where}.{name}")
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ScenarioError(f"{where}: missing required key {name!r} for {tp.__name__}")
        try:
            return tp(**kwargs)
        except ScenarioError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{where}: expected a list, found {type(value).__name__} {value!r}")
        return [_from_plain(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where}: expected a number, found {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, found {value!r}")
        return int(value)
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, found {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true/false, found {value!r}")
        return value
    raise ScenarioError(f"{where}: unsupported type {_type_name(tp)}")
