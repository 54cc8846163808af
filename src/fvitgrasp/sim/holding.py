"""Did the object stay where the pads took it? The source camera watches the gripper.

A pick that closes far from the object's centre of mass can hold at the squeeze and still
turn about the closing axis once the object leaves the floor: a mustard bottle lying on its
broad side, taken across its 9.5 cm body, turned 65 degrees in the pads during the lift and
slid out while carried, landing outside both bins (drop seed 7605). Carried on, such a pick is
lost; released over the source bin straight away, it is a re-pick.

The check uses only what a robot has: the source camera's depth image, the joint positions
(forward kinematics give the gripper's pose ``X_WG`` and the jaws' opening) and the bins' and
gripper's known geometry. The simulator's true object pose never enters: it judges success
only. The object's points around the pads are taken at the end of the squeeze and again at
the end of the lift, each expressed in the gripper's frame G (``p_G``); an object that
held is (nearly) the same point set in G at both moments, one that turned is that set
rotated. Point-to-point ICP measures the rotation (:func:`turn_in_pads`).

A turn does not always end in a fall: a gelatin box pinched while leaning on a wall swings
69 degrees to hang and is placed (seed 100), a mustard bottle on its narrow side turns 50
and is placed (seed 5100). So the episodes record the turn of every pick and, by default,
carry on (``EpisodeOptions.put_back_turn_deg`` puts turned picks back).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fvitgrasp.geometry.camera import CameraIntrinsics, depth_to_points_C, transform_points
from fvitgrasp.geometry.gripper import WSG_50, GripperSpec

#: a pick the camera saw turn more than this (degrees) in the pads counts as turned in the
#: reports; picks that held without turning measured at most 1.4 (15 hybrid picks, seeds
#: 7605-7607, five objects)
TURNED_DEG = 20.0
#: what the pads hold is taken to reach no further than this beyond the farthest point the
#: look before the pick saw of the object (m), measured from the pads' middle
REACH_MARGIN = 0.02
#: points within this of the gripper's collision boxes are the gripper, not the object (m)
GRIPPER_MARGIN = 0.005
#: the rim of the bin (and anything below it outside its interior) is at least this far
#: below a point that counts as held (m)
ABOVE_RIM = 0.01


def pads_centre_G(gripper: GripperSpec = WSG_50) -> np.ndarray:
    """The middle of the contact pads in G: where a held object is held."""
    return np.array([0.0, gripper.finger_tip_y - gripper.contact_length / 2, 0.0])


def points_near_pads(depth: np.ndarray, intrinsics: CameraIntrinsics, X_WC: np.ndarray,
                     depth_range: tuple[float, float], X_WG: np.ndarray, opening: float,
                     reach: float, interior_lo_W: np.ndarray, interior_hi_W: np.ndarray, rim_z_W: float,
                     gripper: GripperSpec = WSG_50, voxel: float = 0.004) -> np.ndarray:
    """The object's points in G (N, 3), one per ``voxel``: the depth pixels whose world
    points lie within ``reach`` of the pads' middle, in front of the palm, outside the
    gripper's own boxes (at ``opening``, grown by :data:`GRIPPER_MARGIN`) and either inside
    the bin's interior box (``interior_lo_W``, ``interior_hi_W``: floor and walls cut) or
    :data:`ABOVE_RIM` over its rim (``rim_z_W``; a lifted object may overhang a wall).

    Only the pixels of the reach sphere's image are lifted: a few thousand, not the image."""
    d = np.asarray(depth)
    d = d[:, :, 0] if d.ndim == 3 else d
    X_WC, X_WG = np.asarray(X_WC, dtype=float), np.asarray(X_WG, dtype=float)
    centre_W = X_WG[:3, :3] @ pads_centre_G(gripper) + X_WG[:3, 3]
    u0, v0, u1, v1 = _sphere_pixels(centre_W, reach, X_WC, intrinsics)
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 3))
    K = intrinsics
    window = CameraIntrinsics(u1 - u0, v1 - v0, K.fx, K.fy, K.cx - u0, K.cy - v0)
    p_C, _ = depth_to_points_C(d[v0:v1, u0:u1], window, depth_range[0], depth_range[1])
    p_W = transform_points(X_WC, p_C)
    p_G = transform_points(np.linalg.inv(X_WG), p_W)
    keep = (np.linalg.norm(p_G - pads_centre_G(gripper), axis=1) < reach) & (p_G[:, 1] > gripper.finger_base_y)
    inside = np.all((p_W >= interior_lo_W) & (p_W <= interior_hi_W), axis=1)
    keep &= inside | (p_W[:, 2] > rim_z_W + ABOVE_RIM)
    for lo, hi in gripper.collision_boxes(float(np.clip(opening, 0.0, gripper.max_opening))):
        keep &= ~np.all((p_G >= lo - GRIPPER_MARGIN) & (p_G <= hi + GRIPPER_MARGIN), axis=1)
    p = p_G[keep]
    if not len(p):
        return p
    _, first = np.unique(np.floor(p / voxel).astype(np.int64), axis=0, return_index=True)
    return p[np.sort(first)]


def _sphere_pixels(centre_W: np.ndarray, radius: float, X_WC: np.ndarray,
                   K: CameraIntrinsics) -> tuple[int, int, int, int]:
    """A pixel window ``(u0, v0, u1, v1)`` (end exclusive, clipped to the image) that holds
    the image of the sphere; the whole image when the sphere reaches the camera's plane."""
    c_C = transform_points(np.linalg.inv(X_WC), centre_W[None])[0]
    if c_C[2] - radius <= 1e-3:
        return 0, 0, K.width, K.height
    half_u = K.fx * radius / (c_C[2] - radius)
    half_v = K.fy * radius / (c_C[2] - radius)
    u, v = K.fx * c_C[0] / c_C[2] + K.cx, K.fy * c_C[1] / c_C[2] + K.cy
    u0, u1 = int(max(np.floor(u - half_u), 0)), int(min(np.ceil(u + half_u) + 1, K.width))
    v0, v1 = int(max(np.floor(v - half_v), 0)), int(min(np.ceil(v + half_v) + 1, K.height))
    return u0, v0, u1, v1


@dataclass(frozen=True)
class Turn:
    """How the object moved in the pads between two views: ``angle_deg`` (the rotation ICP
    found, degrees; NaN when either view held fewer than ``min_points``), ``residual_m`` (the
    median distance of the later points to the earlier ones once aligned) and the points."""

    angle_deg: float
    residual_m: float
    n_before: int
    n_after: int

    @property
    def measured(self) -> bool:
        return bool(np.isfinite(self.angle_deg))


def turn_in_pads(p_G_before: np.ndarray, p_G_after: np.ndarray, *, iterations: int = 60,
                 keep_fraction: float = 0.9, min_points: int = 30) -> Turn:
    """The rotation that takes the later points onto the earlier ones, both in G, by
    point-to-point ICP from the identity (an object that held needs none). Each step keeps
    the ``keep_fraction`` closest pairs: the two views see slightly different parts of the
    object (the camera looks at it from another height after the lift)."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    a, b = np.asarray(p_G_before, dtype=float), np.asarray(p_G_after, dtype=float)
    if len(a) < min_points or len(b) < min_points:
        return Turn(float("nan"), float("nan"), len(a), len(b))
    tree = cKDTree(a)
    R, t = np.eye(3), np.zeros(3)
    for _ in range(iterations):
        moved = b @ R.T + t
        dist, idx = tree.query(moved)
        pairs = dist <= np.quantile(dist, keep_fraction)
        src, dst = moved[pairs], a[idx[pairs]]
        c_src, c_dst = src.mean(axis=0), dst.mean(axis=0)
        step, _ = Rotation.align_vectors(dst - c_dst, src - c_src)
        dR = step.as_matrix()
        R, t = dR @ R, dR @ (t - c_src) + c_dst
        if np.degrees(step.magnitude()) < 0.05:
            break
    dist, _ = tree.query(b @ R.T + t)
    angle = float(np.degrees(Rotation.from_matrix(R).magnitude()))
    return Turn(angle, float(np.median(dist)), len(a), len(b))
