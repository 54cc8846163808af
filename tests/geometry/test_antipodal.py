"""Antipodal grasp sampling and scoring on point clouds of known shapes."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.antipodal import (
    REJECT_REASONS,
    antipodal_candidate_frames,
    evaluate_grasps,
    sample_antipodal_grasps,
)
from fvitgrasp.geometry.camera import invert_pose, transform_points
from fvitgrasp.geometry.gripper import WSG_50
from fvitgrasp.geometry.pointcloud import estimate_normals_and_curvature

BOX_SIZE = np.array([0.06, 0.04, 0.08])  # x, y, z of the box, standing on the floor z = 0
YAW = 0.5
FLOOR = np.array([[[-1.0, -1.0, -0.1], [1.0, 1.0, 0.0]]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box_cloud(spacing: float = 0.003, seed: int = 0):
    """Points on the top and the four sides of a yawed box, with PCA normals oriented
    outwards (one viewpoint per point, far out along its face) and surface variation, plus
    the box rotation and centre."""
    sx, sy, sz = BOX_SIZE

    def grid(a, b):
        u = np.arange(-a / 2 + spacing / 2, a / 2, spacing)
        v = np.arange(-b / 2 + spacing / 2, b / 2, spacing)
        U, V = np.meshgrid(u, v, indexing="ij")
        return U.ravel(), V.ravel()

    faces = []
    u, v = grid(sx, sy)
    faces.append(np.column_stack([u, v, np.full_like(u, sz / 2)]))
    u, v = grid(sy, sz)
    faces += [np.column_stack([np.full_like(u, s * sx / 2), u, v]) for s in (-1, 1)]
    u, v = grid(sx, sz)
    faces += [np.column_stack([u, np.full_like(u, s * sy / 2), v]) for s in (-1, 1)]
    p_B = np.vstack(faces)
    R_WB = _rot_z(YAW)
    centre = np.array([0.0, 0.0, sz / 2])
    p_W = p_B @ R_WB.T + centre
    p_W += np.random.default_rng(seed).normal(scale=2e-4, size=p_W.shape)
    n_W, curvature = estimate_normals_and_curvature(p_W, k=15, viewpoint_W=p_W + 10 * (p_W - centre))
    return p_W, n_W, curvature, R_WB, centre


def _top_down_pose(closing_axis_W: np.ndarray, p_WG: np.ndarray) -> np.ndarray:
    """X_WG approaching straight down (+y_G = -z_W) with the given horizontal closing axis."""
    x = closing_axis_W / np.linalg.norm(closing_axis_W)
    y = np.array([0.0, 0.0, -1.0])
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    X[:3, 3] = p_WG
    return X


def _pose_with_tips_at(closing_axis_W, centre_xy, tip_z):
    """Top-down pose whose finger tips are at height tip_z above centre_xy."""
    return _top_down_pose(closing_axis_W, np.array([*centre_xy, tip_z + WSG_50.finger_tip_y]))


@pytest.fixture(scope="module")
def box():
    return _box_cloud()


def test_box_grasps_close_across_opposite_faces(box):
    p_W, n_W, curv, R_WB, centre = box
    grasps = sample_antipodal_grasps(
        p_W, n_W, WSG_50, np.random.default_rng(1), n_seeds=60, obstacles_W=FLOOR, curvature=curv, max_grasps=10
    )
    assert len(grasps) == 10 and grasps.n_evaluated == 60 * 5 * 2
    assert np.all(np.diff(grasps.score) <= 0), "best first"
    for i in range(len(grasps)):
        X = grasps.X_WG[i]
        x_B = np.abs(R_WB.T @ X[:3, 0])  # closing axis in box coordinates
        axis = int(np.argmax(x_B))
        # Parallel to a side-face normal (box x or y), not diagonal across an edge or corner.
        assert axis in (0, 1) and x_B[axis] > 0.99, x_B
        # Jaws on the two opposite faces: the object between them is as wide as the box
        # along that axis, and the gripper is centred on the box along the closing axis.
        assert abs(grasps.width[i] - BOX_SIZE[axis]) < 0.004
        offset_along_axis = (X[:3, 3] - centre) @ X[:3, 0]
        assert abs(offset_along_axis) < 0.002
        assert grasps.antipodality[i] > 0.95
    assert grasps.top_down[0] > 0.99  # approach from above preferred


def test_returned_grasps_do_not_penetrate_cloud_or_floor(box):
    p_W, n_W, curv, _, _ = box
    grasps = sample_antipodal_grasps(
        p_W, n_W, WSG_50, np.random.default_rng(2), n_seeds=40, n_rotations=7, obstacles_W=FLOOR, max_grasps=50
    )  # no curvature: the geometric checks must hold either way
    assert len(grasps) > 10
    boxes = WSG_50.collision_boxes()
    corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for b in boxes for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    for X in grasps.X_WG:
        p_G = transform_points(invert_pose(X), p_W)  # independent float64 re-check
        for b in boxes:
            assert not np.any(np.all((p_G > b[0]) & (p_G < b[1]), axis=1))
        assert transform_points(X, corners)[:, 2].min() >= -1e-9  # every gripper corner above the floor


def test_face_grasp_outscores_a_grasp_across_the_corners(box):
    p_W, n_W, curv, R_WB, centre = box
    face_axis = R_WB[:, 0]  # across the 6 cm faces
    diagonal = R_WB @ np.array([1.0, 1.0, 0.0])  # 45 degrees: the jaws meet two vertical edges
    tip_z = 0.05
    X = np.stack(
        [_pose_with_tips_at(face_axis, centre[:2], tip_z), _pose_with_tips_at(diagonal, centre[:2], tip_z)]
    )
    ev = evaluate_grasps(p_W, n_W, X, WSG_50, obstacles_W=FLOOR, curvature=curv)
    assert ev.valid.all(), ev.reason
    assert ev.antipodality[0] > 0.9
    # Both faces at an edge are 45 degrees off the closing axis, (n.x)^2 = 0.5, and the PCA
    # normals right at the edge (which bisect it) are discounted by their curvature.
    assert ev.antipodality[1] < 0.5
    assert ev.score[0] > ev.score[1] + 0.4
    np.testing.assert_allclose(ev.width[1], (BOX_SIZE[0] + BOX_SIZE[1]) / np.sqrt(2), atol=0.004)
    # Without curvature the bisecting edge normals make the corner grasp look better than it is.
    plain = evaluate_grasps(p_W, n_W, X, WSG_50, obstacles_W=FLOOR)
    assert plain.antipodality[1] > ev.antipodality[1] + 0.1
    assert plain.score[0] > plain.score[1]


def test_a_jaw_without_a_visible_opposing_face_scores_at_most_half(box):
    p_W, n_W, curv, R_WB, centre = box
    # Pads from 15 mm below the top face to above it: the top face is between the jaws.
    X = _pose_with_tips_at(R_WB[:, 0], centre[:2], BOX_SIZE[2] - 0.015)
    full = evaluate_grasps(p_W, n_W, X, WSG_50, curvature=curv)
    # As seen by a camera on the -x side of the box: the +x face is missing, so the right
    # jaw's band holds only the top face's edge (normals +z_W, perpendicular to x_G).
    x_B = (p_W - centre) @ R_WB[:, 0]
    keep = x_B < BOX_SIZE[0] / 2 - 0.001
    one_sided = evaluate_grasps(p_W[keep], n_W[keep], X, WSG_50, curvature=curv[keep])
    assert full.valid[0] and one_sided.valid[0]
    assert one_sided.antipodality[0] < 0.55 and one_sided.antipodality[0] < full.antipodality[0] - 0.15
    np.testing.assert_allclose(one_sided.width[0], full.width[0], atol=0.003)
    # Only the -x face: both jaws' bands hold the same points, which face the left jaw only.
    face = x_B < -BOX_SIZE[0] / 2 + 0.001
    sliver = evaluate_grasps(p_W[face], n_W[face], X, WSG_50, min_contact_points=1)
    assert sliver.reason[0] == "too_thin" and sliver.antipodality[0] < 0.55


def test_candidate_penetrating_the_cloud_is_rejected(box):
    p_W, n_W, curv, R_WB, centre = box
    axis = R_WB[:, 0]
    tip_z = 0.05
    good = _pose_with_tips_at(axis, centre[:2], tip_z)
    # Right finger pushed into the box: shift the gripper 5 cm along -x_G and do not recentre.
    finger_in = _pose_with_tips_at(axis, centre[:2] - 0.05 * axis[:2], tip_z)
    ev = evaluate_grasps(p_W, n_W, np.stack([good, finger_in]), WSG_50, recentre=False)
    assert ev.valid[0] and not ev.valid[1]
    assert ev.reason[1] == "cloud_collision" and np.isinf(ev.score[1])
    # Palm pushed into the top face: tips so low that the palm is below the box's top,
    # which no recentring along x_G can fix.
    palm_in = _pose_with_tips_at(axis, centre[:2], BOX_SIZE[2] - (WSG_50.finger_tip_y - WSG_50.finger_base_y) - 0.01)
    ev = evaluate_grasps(p_W, n_W, palm_in, WSG_50)
    assert ev.reason[0] == "cloud_collision"


def test_jaws_that_would_close_on_a_bin_wall_are_rejected(box):
    """Seed 2901's standing sugar box: both fingers clear of the wall, one beside the box
    inside the bin and one outside the bin, so the jaws close on the box *and* the wall
    between them, and the box stays when the gripper lifts (traced three times in a row)."""
    p_W, n_W, curv, R_WB, centre = box
    # the box turned back to the world axes, its 4 cm side along world y
    p_A = (p_W - centre) @ R_WB + centre
    n_A = n_W @ R_WB
    axis = np.array([0.0, 1.0, 0.0])
    pose = _pose_with_tips_at(axis, centre[:2], 0.05)
    half_gap = WSG_50.pad_gap() / 2
    face = BOX_SIZE[1] / 2
    wall = np.array([[[-0.3, face + 0.01, 0.0], [0.3, half_gap - 0.01, 0.07]]])  # between box and finger
    assert wall[0, 1, 1] - wall[0, 0, 1] > 0.01  # a real wall, 1 cm from both the box and the finger
    clear = evaluate_grasps(p_A, n_A, pose, WSG_50, obstacles_W=FLOOR, curvature=curv)
    walled = evaluate_grasps(p_A, n_A, pose, WSG_50, obstacles_W=np.concatenate([FLOOR, wall]), curvature=curv)
    assert clear.reason.tolist() == [""]
    assert walled.reason.tolist() == ["obstacle_collision"]
    # the same wall beyond the finger (outside the opening) does not stop the grasp
    beyond = wall + np.array([0.0, 0.06, 0.0])
    assert evaluate_grasps(p_A, n_A, pose, WSG_50, obstacles_W=np.concatenate([FLOOR, beyond]),
                           curvature=curv).reason.tolist() == [""]
    # the labels of the shipped synthetic data were made without the check
    assert evaluate_grasps(p_A, n_A, pose, WSG_50, obstacles_W=np.concatenate([FLOOR, wall]), curvature=curv,
                           obstacles_between_jaws=False).reason.tolist() == [""]


def test_other_rejections_name_their_reason(box):
    p_W, n_W, curv, R_WB, centre = box
    axis = R_WB[:, 1]
    far_away = _pose_with_tips_at(axis, [1.0, 1.0], 0.05)
    # A raised floor block (up to half the box's height): finger tips below its top.
    block = np.array([[-1.0, -1.0, -0.1], [1.0, 1.0, BOX_SIZE[2] / 2]])
    into_block = _pose_with_tips_at(axis, centre[:2], BOX_SIZE[2] / 2 - 0.005)
    good = _pose_with_tips_at(axis, centre[:2], 0.05)
    ev = evaluate_grasps(p_W, n_W, np.stack([far_away, into_block, good]), WSG_50, obstacles_W=block)
    assert ev.reason.tolist() == ["empty_closing_region", "obstacle_collision", ""]
    counts = ev.rejection_counts()
    assert set(counts) == set(REJECT_REASONS) and sum(counts.values()) == 2
    demanding = evaluate_grasps(p_W, n_W, good, WSG_50, min_contact_points=int(ev.n_contact[2]) + 1)
    assert demanding.reason[0] == "too_few_contacts"


def test_object_thinner_than_the_closed_pads_is_rejected():
    # A vertical plate 3 mm thick (the closed WSG pads are 5 mm apart), faces normal to x_W.
    thickness = 0.003
    assert thickness < WSG_50.pad_gap(0.0)
    y, z = np.meshgrid(np.arange(-0.03, 0.03, 0.002), np.arange(0.0, 0.08, 0.002), indexing="ij")
    face = np.column_stack([np.zeros(y.size), y.ravel(), z.ravel()])
    p = np.vstack([face - [thickness / 2, 0, 0], face + [thickness / 2, 0, 0]])
    n = np.vstack([np.tile([-1.0, 0, 0], (y.size, 1)), np.tile([1.0, 0, 0], (y.size, 1))])
    ev = evaluate_grasps(p, n, _pose_with_tips_at(np.array([1.0, 0, 0]), [0.0, 0.0], 0.04), WSG_50)
    assert ev.reason[0] == "too_thin"
    np.testing.assert_allclose(ev.width[0], thickness, atol=1e-6)


def test_approach_and_width_filters(box):
    p_W, n_W, curv, R_WB, centre = box
    down = _pose_with_tips_at(R_WB[:, 0], centre[:2], 0.05)
    # The same grasp approached horizontally: rotate about the closing axis by 90 degrees.
    side = down.copy()
    side[:3, 1], side[:3, 2] = down[:3, 2], -down[:3, 1]
    side[:3, 3] = centre - WSG_50.finger_tip_y * 0.5 * side[:3, 1]
    ev = evaluate_grasps(p_W, n_W, np.stack([down, side]), WSG_50, min_top_down=0.2)
    assert ev.reason[0] == "" and ev.reason[1] == "approach_direction"
    # Across the 6 cm faces: a 7 cm minimum width rejects it, 5 cm keeps it.
    assert evaluate_grasps(p_W, n_W, down, WSG_50, min_width=0.07).reason[0] == "too_thin"
    assert evaluate_grasps(p_W, n_W, down, WSG_50, min_width=0.05).valid[0]
    grasps = sample_antipodal_grasps(
        p_W, n_W, WSG_50, np.random.default_rng(4), n_seeds=60, obstacles_W=FLOOR, curvature=curv,
        min_width=0.05, min_top_down=0.9, max_grasps=20,
    )
    assert len(grasps) > 0 and np.all(grasps.width >= 0.05) and np.all(grasps.top_down >= 0.9)
    assert grasps.rejected["too_thin"] > 0  # the 4 cm grasps were there to be rejected


def test_obstacle_check_is_exact_for_a_tilted_gripper():
    """The separating-axis test agrees with the lowest gripper corner against the floor."""
    # A single far-away point keeps the cloud check out of the way; rejection order puts
    # "empty_closing_region" first, so look at obstacle hits through the reason of a pose
    # that has a point between the jaws.
    rng = np.random.default_rng(3)
    boxes = WSG_50.collision_boxes()
    corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for b in boxes for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, a, b, c = q
        R = np.array(
            [[1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)],
             [2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)],
             [2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)]]
        )
        for gap in (+1e-3, -1e-3):
            X = np.eye(4)
            X[:3, :3] = R
            lowest = (corners @ R.T)[:, 2].min()
            X[:3, 3] = [0.0, 0.0, gap - lowest]
            point = transform_points(X, np.array([[0.0, WSG_50.finger_tip_y - 0.01, 0.0]]))
            normal = X[:3, 0][None]
            ev = evaluate_grasps(point, normal, X, WSG_50, obstacles_W=FLOOR, recentre=False, min_contact_points=1)
            hit = ev.reason[0] == "obstacle_collision"
            assert hit == (gap < 0), (gap, ev.reason[0])


def test_obstacles_out_of_reach_are_skipped_without_changing_any_answer():
    """Skipping obstacles beyond the gripper's reach gives the all-obstacles answer, on
    random poses around boxes placed just inside and just outside that reach."""
    from fvitgrasp.geometry.antipodal import _boxes_overlap_obstacles, _obstacles_within_reach

    rng = np.random.default_rng(5)
    swept = WSG_50.collision_boxes()
    swept[:, 0, 1] -= 0.1
    corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(8, 3)
    reach = np.linalg.norm(np.where(corners[None] == 0, swept[:, None, 0], swept[:, None, 1]), axis=-1).max()
    lo = rng.uniform(-0.05, 0.05, size=(40, 3)) + rng.choice([-1, 1], size=(40, 3)) * rng.uniform(
        0.5 * reach, 1.3 * reach, size=(40, 1))
    obstacles = np.stack([lo, lo + rng.uniform(0.01, 0.1, size=(40, 3))], axis=1)
    q = rng.normal(size=(300, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, a, b, c = q.T
    R = np.stack([np.stack([1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)], -1),
                  np.stack([2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)], -1),
                  np.stack([2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)], -1)], 1)
    p = rng.uniform(-0.03, 0.03, size=(300, 3))
    near = _obstacles_within_reach(obstacles, p, reach)
    every = _boxes_overlap_obstacles(swept, R, p, obstacles)
    assert 0 < len(near) < len(obstacles)  # some skipped, some kept
    assert 0 < every.sum() < len(every)     # some poses touch, some do not
    np.testing.assert_array_equal(_boxes_overlap_obstacles(swept, R, p, near), every)


def test_candidate_frames_put_the_seed_on_the_open_left_finger():
    p = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.5]])
    n = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # a side normal and a vertical one
    rolls, depths = np.array([-0.5, 0.0, 0.5]), np.array([0.01, 0.02])
    X = antipodal_candidate_frames(p, n, WSG_50, rolls, depths)
    assert X.shape == (12, 4, 4)
    R = X[:, :3, :3]
    np.testing.assert_allclose(np.einsum("cij,cik->cjk", R, R), np.broadcast_to(np.eye(3), (12, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[:6, :, 0], np.tile(-n[0], (6, 1)))  # x_G into the object
    # Roll 0, side normal: straight down approach.
    np.testing.assert_allclose(X[2, :3, 1], [0, 0, -1], atol=1e-12)
    for c, (seed, d) in enumerate([(s, d) for s in range(2) for _ in rolls for d in depths]):
        p_G = transform_points(invert_pose(X[c]), p[seed])[0]
        np.testing.assert_allclose(p_G, [-WSG_50.max_gap / 2, WSG_50.finger_tip_y - d, 0.0], atol=1e-12)


def test_top_face_seeds_get_straight_down_candidates():
    p = np.array([[0.1, 0.2, 0.03]])
    n = np.array([[0.0, 0.1, 1.0]])  # an upward face, slightly tilted
    X = antipodal_candidate_frames(p, n, WSG_50, np.zeros(4), np.array([0.01]), top_face_cos=0.9, yaw_offsets=[0.3])
    np.testing.assert_allclose(X[:, :3, 1], np.tile([0.0, 0.0, -1.0], (4, 1)), atol=1e-12)  # approach down
    yaws = np.arctan2(X[:, 1, 0], X[:, 0, 0])
    np.testing.assert_allclose(np.mod(yaws - 0.3, np.pi), np.pi * np.arange(4) / 4, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(X[:, :3, :3]), 1.0)
    for Xc in X:  # the seed sits between the jaws, 1 cm above the finger tips
        np.testing.assert_allclose(transform_points(invert_pose(Xc), p)[0], [0, WSG_50.finger_tip_y - 0.01, 0], atol=1e-12)


def test_flat_box_seen_from_above_is_picked_across_its_sides():
    """A 9 x 7 x 2.8 cm box lying flat, seen from straight above (top face only, plus the
    sides' upper rims): seeds are nearly all on the top face."""
    size = np.array([0.09, 0.07, 0.028])
    g = np.arange(-0.5, 0.5, 1 / 30)
    U, V = np.meshgrid(g, g, indexing="ij")
    top = np.column_stack([U.ravel() * size[0], V.ravel() * size[1], np.full(U.size, size[2])])
    rim_z = np.linspace(size[2] - 0.01, size[2], 4)
    rims = []
    for sx in (-1, 1):
        yy, zz = np.meshgrid(g * size[1], rim_z, indexing="ij")
        rims.append(np.column_stack([np.full(yy.size, sx * size[0] / 2), yy.ravel(), zz.ravel()]))
    for sy in (-1, 1):
        xx, zz = np.meshgrid(g * size[0], rim_z, indexing="ij")
        rims.append(np.column_stack([xx.ravel(), np.full(xx.size, sy * size[1] / 2), zz.ravel()]))
    p = np.vstack([top, *rims])
    centre = np.array([0.0, 0.0, size[2] / 2])
    n, curv = estimate_normals_and_curvature(p, k=12, viewpoint_W=p + 10 * (p - centre))
    kw = dict(n_seeds=40, obstacles_W=FLOOR, curvature=curv, min_top_down=0.9, seed_mask=p[:, 2] > size[2] - 1e-9)
    found = sample_antipodal_grasps(p, n, WSG_50, np.random.default_rng(0), **kw)
    assert len(found) > 0 and found.top_face.all()
    best = found.X_WG[0]
    assert found.top_down[0] > 0.99
    across = int(np.argmax(np.abs(best[:3, 0])))
    assert across in (0, 1) and abs(best[across, 0]) > 0.97  # closes across two opposite sides
    np.testing.assert_allclose(found.width[0], size[across], atol=0.006)
    # Without the straight-down candidates, top-face seeds only give sideways approaches.
    none = sample_antipodal_grasps(p, n, WSG_50, np.random.default_rng(0), top_face_cos=None, **kw)
    assert len(none) == 0 and none.rejected["approach_direction"] == none.n_evaluated


def test_sampling_is_reproducible_and_honours_the_seed_mask(box):
    p_W, n_W, curv, _, _ = box
    mask = p_W[:, 2] > 0.04  # upper half only
    kw = dict(n_seeds=30, obstacles_W=FLOOR, seed_mask=mask, curvature=curv)
    a = sample_antipodal_grasps(p_W, n_W, WSG_50, np.random.default_rng(7), **kw)
    b = sample_antipodal_grasps(p_W, n_W, WSG_50, np.random.default_rng(7), **kw)
    np.testing.assert_array_equal(a.X_WG, b.X_WG)
    assert len(a) > 0 and mask[a.seed_index].all()
    assert np.all(curv[a.seed_index] < 0.03)  # no seeds on edges
    assert "grasps from 300 candidates" in a.summary()


def test_bad_input_is_a_clear_error(box):
    p_W, n_W, curv, _, _ = box
    with pytest.raises(ValueError, match="n_W must match"):
        sample_antipodal_grasps(p_W, n_W[:10], WSG_50, np.random.default_rng(0))
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        sample_antipodal_grasps(p_W, n_W, WSG_50, 0)
    with pytest.raises(TypeError, match="unknown scoring option"):
        sample_antipodal_grasps(p_W, n_W, WSG_50, np.random.default_rng(0), top_down=1.0)
    with pytest.raises(ValueError, match="obstacles_W"):
        evaluate_grasps(p_W, n_W, np.eye(4), WSG_50, obstacles_W=np.zeros((2, 3, 3)))
    nothing = sample_antipodal_grasps(p_W, n_W, WSG_50, np.random.default_rng(0), seed_mask=np.zeros(len(p_W), bool))
    assert len(nothing) == 0 and nothing.X_WG.shape == (0, 4, 4) and "0 grasps from 0 candidates" in nothing.summary()
    scaled = np.diag([2.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"X_WG\[1\] does not hold a rotation"):
        evaluate_grasps(p_W, n_W, np.stack([np.eye(4), scaled]), WSG_50)


def _random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, a, b, c = q.T
    return np.stack([np.stack([1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)], -1),
                     np.stack([2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)], -1),
                     np.stack([2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)], -1)], 1)


def _overlap_reference(box_G, R, p, obstacle) -> bool:
    """One oriented box against one axis-aligned box, all 15 separating axes, one at a time."""
    h_b, c_b = (box_G[1] - box_G[0]) / 2, p + R @ ((box_G[1] + box_G[0]) / 2)
    h_o, c_o = (obstacle[1] - obstacle[0]) / 2, (obstacle[1] + obstacle[0]) / 2
    axes = [np.eye(3)[i] for i in range(3)] + [R[:, j] for j in range(3)] \
        + [np.cross(np.eye(3)[i], R[:, j]) for i in range(3) for j in range(3)]
    for a in axes:
        if abs(a @ (c_o - c_b)) > np.abs(a @ R) @ h_b + np.abs(a) @ h_o + 1e-9:
            return False
    return True


def test_obstacle_check_agrees_with_the_full_separating_axis_test():
    """The world axes first for every pose and the other twelve only where those do not
    separate: the same answers as every axis for every pair, on poses among a bin's walls."""
    from fvitgrasp.geometry.antipodal import _boxes_overlap_obstacles

    rng = np.random.default_rng(7)
    swept = WSG_50.swept_collision_boxes(0.1)
    walls = np.array([[[-0.2, -0.3, 0.0], [0.2, 0.3, 0.015]],     # floor
                      [[-0.215, -0.3, 0.0], [-0.2, 0.3, 0.22]],  # two walls
                      [[0.2, -0.3, 0.0], [0.215, 0.3, 0.22]]])
    R = _random_rotations(rng, 150)
    p = rng.uniform([-0.2, -0.3, 0.0], [0.2, 0.3, 0.3], size=(150, 3))
    fast = _boxes_overlap_obstacles(swept, R, p, walls)
    slow = np.array([any(_overlap_reference(b, R[c], p[c], o) for b in swept for o in walls) for c in range(150)])
    assert 0 < slow.sum() < len(slow)
    np.testing.assert_array_equal(fast, slow)
