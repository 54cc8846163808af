"""Rendering and point clouds of one bin: RGB + depth -> cropped, downsampled cloud with normals.

The numpy part (:func:`cloud_from_depth`) goes through ``fvitgrasp.geometry`` only and works
the same for a real camera; the Drake part renders the station's ``RgbdSensor`` outputs.
The crop keeps the points inside the bin's interior (walls and floor cut away with a small
margin), so what remains is the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fvitgrasp.geometry.camera import CameraIntrinsics, depth_to_points_C, transform_points
from fvitgrasp.geometry.pointcloud import crop_box, estimate_normals, voxel_downsample
from fvitgrasp.sim.scenario import BinSpec, CameraSpec


@dataclass
class CloudSettings:
    """Point-cloud processing: voxel edge (m), neighbours for normals, crop margins (m) from
    the walls and above the floor."""

    voxel_size: float = 0.005
    normal_neighbours: int = 20
    wall_margin: float = 0.008
    floor_margin: float = 0.004


@dataclass
class BinObservation:
    """What one camera saw of one bin: images, camera model and the object's cloud in world."""

    bin_name: str
    camera_name: str
    rgb: np.ndarray        # (H, W, 3) uint8
    depth: np.ndarray      # (H, W) float32, metres, inf/0 invalid
    intrinsics: CameraIntrinsics
    X_WC: np.ndarray       # (4, 4)
    p_W: np.ndarray        # (N, 3) cropped, downsampled
    n_W: np.ndarray        # (N, 3) unit normals towards the camera
    crop_lo_W: np.ndarray
    crop_hi_W: np.ndarray
    n_points_raw: int      # points in the crop before downsampling


def intrinsics_of(spec: CameraSpec) -> CameraIntrinsics:
    """The pinhole intrinsics the station's sensor for ``spec`` uses."""
    f = spec.focal_length()
    return CameraIntrinsics(spec.width, spec.height, f, f, spec.width / 2 - 0.5, spec.height / 2 - 0.5)


def bin_interior_box(spec: BinSpec, wall_margin: float, floor_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """World-axis-aligned box (lo, hi) around the bin's interior, shrunk by the margins.

    The bin's interior box is mapped through X_WB; for bins yawed by multiples of 90 degrees
    (the default layout) the result is exact.
    """
    sx, sy, sz = np.asarray(spec.inner_size, dtype=float) / 2
    sx, sy = sx - wall_margin, sy - wall_margin
    z0, z1 = spec.floor_height + floor_margin, spec.floor_height + 2 * sz
    corners_B = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (z0, z1)])
    corners_W = transform_points(spec.X_WB(), corners_B)
    return corners_W.min(axis=0), corners_W.max(axis=0)


def cloud_from_depth(depth: np.ndarray, intrinsics: CameraIntrinsics, X_WC: np.ndarray,
                     lo_W: np.ndarray, hi_W: np.ndarray, settings: CloudSettings,
                     depth_range: tuple[float, float] = (0.0, np.inf)):
    """Depth image -> world points inside [lo_W, hi_W], voxel-downsampled, with normals.

    Returns (p_W (N,3), n_W (N,3), n_points_in_crop). With fewer than 3 points left the
    normals array is empty (N = 0 or the few points) and callers treat the bin as empty.
    """
    p_C, _ = depth_to_points_C(depth, intrinsics, depth_range[0], depth_range[1])
    p_W = transform_points(X_WC, p_C)
    p_W = p_W[crop_box(p_W, lo_W, hi_W)]
    n_raw = len(p_W)
    if n_raw == 0:
        return p_W, np.zeros((0, 3)), 0
    p_W = voxel_downsample(p_W, settings.voxel_size)
    if len(p_W) < 3:
        return p_W, np.zeros((len(p_W), 3)), n_raw
    n_W = estimate_normals(p_W, settings.normal_neighbours, viewpoint_W=X_WC[:3, 3])
    return p_W, n_W, n_raw


def render(station, context, camera_name: str) -> tuple[np.ndarray, np.ndarray]:
    """Render camera ``camera_name`` of the station at ``context``: (rgb uint8 HxWx3, depth HxW)."""
    rgb = station.diagram.GetOutputPort(f"{camera_name}.rgb").Eval(context).data[:, :, :3].copy()
    depth = station.diagram.GetOutputPort(f"{camera_name}.depth").Eval(context).data[:, :, 0].copy()
    return rgb, depth


def observe_bin(station, context, bin_name: str, settings: CloudSettings | None = None) -> BinObservation:
    """Render the camera that watches ``bin_name`` and build the object's cloud in world."""
    settings = settings or CloudSettings()
    scenario = station.scenario
    spec = scenario.camera_for_bin(bin_name)
    rgb, depth = render(station, context, spec.name)
    K = intrinsics_of(spec)
    X_WC = spec.X_WC()
    lo, hi = bin_interior_box(scenario.bin(bin_name), settings.wall_margin, settings.floor_margin)
    p_W, n_W, n_raw = cloud_from_depth(depth, K, X_WC, lo, hi, settings, tuple(spec.depth_range))
    return BinObservation(bin_name, spec.name, rgb, depth, K, X_WC, p_W, n_W, lo, hi, n_raw)
