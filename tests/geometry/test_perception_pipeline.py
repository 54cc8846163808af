"""End to end on a ray-cast scene: two depth cameras -> world cloud -> normals -> grasps.

The depth images are rendered here analytically (rays against a yawed box on the floor), so
the test checks that the camera conventions, the cloud operations and the grasp sampler fit
together the way the simulator uses them, without Drake.
"""

from __future__ import annotations

import numpy as np

from fvitgrasp.geometry.antipodal import sample_antipodal_grasps
from fvitgrasp.geometry.camera import CameraIntrinsics, depth_to_points_C, transform_points
from fvitgrasp.geometry.gripper import WSG_50
from fvitgrasp.geometry.pointcloud import crop_box, estimate_normals_and_curvature, voxel_downsample

BOX_SIZE = np.array([0.07, 0.05, 0.09])
YAW = -0.4
INTR = CameraIntrinsics.from_fov_y(320, 240, np.deg2rad(45))
FLOOR_HALF = 0.25


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """X_WC for a Drake camera (z forward, x right, y down) at ``eye`` looking at ``target``."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    X[:3, 3] = eye
    return X


def _render_depth(X_WC: np.ndarray, R_WB: np.ndarray, p_WB: np.ndarray) -> np.ndarray:
    """z-depth image of the box (centre p_WB, rotation R_WB) on a floor tile at z = 0;
    +inf where a ray meets neither (Drake's 'too far')."""
    v, u = np.mgrid[0 : INTR.height, 0 : INTR.width]
    d_C = INTR.rays_C(np.column_stack([u.ravel(), v.ravel()]))  # z_C = 1: ray parameter = depth
    d_W = d_C @ X_WC[:3, :3].T
    o_W = X_WC[:3, 3]
    t_floor = np.where(d_W[:, 2] < 0, -o_W[2] / np.where(d_W[:, 2] < 0, d_W[:, 2], -1.0), np.inf)
    floor_hit = o_W[None, :2] + t_floor[:, None] * d_W[:, :2]
    t_floor[np.any(np.abs(floor_hit) > FLOOR_HALF, axis=1)] = np.inf  # a finite floor tile
    o_B = R_WB.T @ (o_W - p_WB)
    d_B = d_W @ R_WB
    half = BOX_SIZE / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o_B) / d_B
        t2 = (half - o_B) / d_B
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_near <= t_far) & (t_near > 0)
    t_box = np.where(hit, t_near, np.inf)
    return np.minimum(t_floor, t_box).reshape(INTR.height, INTR.width)


def test_two_camera_cloud_gives_face_to_face_top_down_grasps():
    R_WB = np.array([[np.cos(YAW), -np.sin(YAW), 0], [np.sin(YAW), np.cos(YAW), 0], [0, 0, 1.0]])
    p_WB = np.array([0.02, -0.01, BOX_SIZE[2] / 2])
    target = np.array([0.0, 0.0, 0.03])
    cameras = [_look_at(np.array([0.35, 0.25, 0.45]), target), _look_at(np.array([-0.3, -0.3, 0.5]), target)]

    clouds, viewpoints = [], []
    for X_WC in cameras:
        depth = _render_depth(X_WC, R_WB, p_WB)
        assert np.isinf(depth).any() and np.isfinite(depth).any()
        p_C, _ = depth_to_points_C(depth.astype(np.float32), INTR, max_depth=2.0)
        p_W = transform_points(X_WC, p_C)
        # Every rendered point is on the floor or on the box surface: conventions agree.
        p_B = (p_W - p_WB) @ R_WB
        on_box = np.all(np.abs(p_B) <= BOX_SIZE / 2 + 1e-6, axis=1)
        assert np.all(on_box | (np.abs(p_W[:, 2]) < 1e-6))
        above_floor = crop_box(p_W, [-0.3, -0.3, 0.003], [0.3, 0.3, 0.3])
        clouds.append(p_W[above_floor])
        viewpoints.append(np.tile(X_WC[:3, 3], (int(above_floor.sum()), 1)))
    p_W, view_W = voxel_downsample(np.vstack(clouds), 0.004, np.vstack(viewpoints))
    n_W, curvature = estimate_normals_and_curvature(p_W, k=15, viewpoint_W=view_W)
    assert 1000 < len(p_W) < 6000

    floor = np.array([[-1.0, -1.0, -0.1], [1.0, 1.0, 0.0]])
    grasps = sample_antipodal_grasps(
        p_W, n_W, WSG_50, np.random.default_rng(0), n_seeds=80, obstacles_W=floor, curvature=curvature, max_grasps=5
    )
    assert len(grasps) == 5, grasps.summary()
    for i in range(len(grasps)):
        x_B = np.abs(R_WB.T @ grasps.X_WG[i, :3, 0])
        axis = int(np.argmax(x_B))
        assert axis in (0, 1) and x_B[axis] > 0.98
        assert abs(grasps.width[i] - BOX_SIZE[axis]) < 0.008
        assert grasps.top_down[i] > 0.8
    assert grasps.antipodality[0] > 0.7
