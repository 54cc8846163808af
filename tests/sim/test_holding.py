"""The in-hand check: the object's points around the pads, and the turn between two views."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fvitgrasp.geometry.camera import CameraIntrinsics
from fvitgrasp.geometry.gripper import WSG_50
from fvitgrasp.sim.holding import pads_centre_G, points_near_pads, turn_in_pads


def _box_surface(size, n=2000, seed=0):
    """Points on the surface of a box of ``size`` centred at the origin."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.5, 0.5, size=(n, 3)) * size
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.sign(rng.uniform(-1, 1, n)) * np.asarray(size)[axis] / 2
    return p


@pytest.mark.parametrize("angle", [10.0, 30.0, 60.0])
def test_turn_in_pads_measures_a_turn_about_the_closing_axis(angle):
    """A bottle-sized box held 2 cm off its middle, turned about the closing axis x_G through
    the pads: the angle comes back within a degree and a half."""
    centre = pads_centre_G()
    before = _box_surface((0.095, 0.056, 0.19)) + centre + [0, 0.01, 0.02]
    R = Rotation.from_euler("x", angle, degrees=True).as_matrix()
    after = (before - centre) @ R.T + centre
    turn = turn_in_pads(before, after)
    assert turn.measured and turn.angle_deg == pytest.approx(angle, abs=1.5)
    assert turn.residual_m < 0.003


def test_an_object_that_held_turns_by_almost_nothing():
    """The same object seen twice with a millimetre of noise and a part of it hidden in the
    second view (the camera looks from another height after the lift)."""
    rng = np.random.default_rng(1)
    before = _box_surface((0.06, 0.09, 0.03), seed=2) + pads_centre_G()
    after = before[before[:, 2] < 0.01] + rng.normal(scale=0.001, size=(int((before[:, 2] < 0.01).sum()), 3))
    turn = turn_in_pads(before, after)
    assert turn.measured and turn.angle_deg < 2.0


def test_too_few_points_is_not_a_measurement():
    turn = turn_in_pads(np.zeros((5, 3)), np.zeros((100, 3)))
    assert not turn.measured and turn.n_before == 5


def _looking_down():
    """A camera 1 m above the world origin, looking straight down (640x480)."""
    K = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
    X_WC = np.eye(4)
    X_WC[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    X_WC[2, 3] = 1.0
    return K, X_WC


def _gripper_down(pads_W):
    """X_WG of a gripper approaching straight down, its pads' middle at ``pads_W``, closing
    along world x."""
    X_WG = np.eye(4)
    X_WG[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # x_G = x_W, y_G = -z_W, z_G = y_W
    X_WG[:3, 3] = np.asarray(pads_W) - X_WG[:3, :3] @ pads_centre_G()
    return X_WG


def _to_world_boxes(X_WG, boxes_G):
    corners = np.array([[[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
                        for b in boxes_G])
    c_W = corners @ X_WG[:3, :3].T + X_WG[:3, 3]
    return np.stack([c_W.min(axis=1), c_W.max(axis=1)], axis=1)


def test_points_near_pads_keep_the_object_and_drop_floor_gripper_and_what_is_far():
    """A rendered-like depth image of a floor, a block of 4 x 10 x 6 cm between the jaws and
    the gripper itself (palm and fingers, seen from above): the points kept are the block's
    top, none of the floor, none within the gripper's boxes, none beyond the reach; and they
    are all such pixels, not a window's worth."""
    K, X_WC = _looking_down()
    opening = 0.045
    X_WG = _gripper_down([0.0, 0.0, 0.03])
    v, u = np.mgrid[0:K.height, 0:K.width]
    x_over_z, y_over_z = (u - K.cx) / K.fx, -(v - K.cy) / K.fy
    height = np.zeros(u.shape)
    block = (0.02, 0.05, 0.06)

    def raise_to(top, lo_x, hi_x, lo_y, hi_y):
        z = 1.0 - top
        inside = (x_over_z * z >= lo_x) & (x_over_z * z <= hi_x) & (y_over_z * z >= lo_y) & (y_over_z * z <= hi_y)
        np.maximum(height, np.where(inside, top, 0.0), out=height)

    raise_to(block[2], -block[0], block[0], -block[1], block[1])
    boxes_W = _to_world_boxes(X_WG, WSG_50.collision_boxes(opening))
    for lo, hi in boxes_W:
        raise_to(hi[2], lo[0], hi[0], lo[1], hi[1])
    depth = (1.0 - height).astype(np.float32)
    lo_W, hi_W, rim = np.array([-0.2, -0.2, 0.004]), np.array([0.2, 0.2, 0.15]), 0.1

    reach = 0.08
    p_G = points_near_pads(depth, K, X_WC, (0.1, 2.0), X_WG, opening, reach, lo_W, hi_W, rim, voxel=1e-6)
    assert len(p_G) > 200
    p_W = p_G @ X_WG[:3, :3].T + X_WG[:3, 3]
    assert np.allclose(p_W[:, 2], block[2], atol=1e-4)  # the block's top: no floor, no palm
    assert np.all(np.abs(p_W[:, 0]) <= block[0] + 1e-3) and np.all(np.abs(p_W[:, 1]) <= block[1] + 1e-3)
    assert np.all(np.linalg.norm(p_G - pads_centre_G(), axis=1) < reach)
    for lo, hi in WSG_50.collision_boxes(opening):
        assert not np.any(np.all((p_G >= lo - 0.005) & (p_G <= hi + 0.005), axis=1))
    # every block-top pixel that passes the same tests is there
    z = depth.astype(float)
    all_W = np.stack([x_over_z * z, y_over_z * z, 1.0 - z], axis=-1).reshape(-1, 3)
    all_G = (all_W - X_WG[:3, 3]) @ X_WG[:3, :3]
    expect = (np.abs(all_W[:, 2] - block[2]) < 1e-4) & (np.linalg.norm(all_G - pads_centre_G(), axis=1) < reach)
    for lo, hi in WSG_50.collision_boxes(opening):
        expect &= ~np.all((all_G >= lo - 0.005) & (all_G <= hi + 0.005), axis=1)
    assert len(p_G) == int(expect.sum())
