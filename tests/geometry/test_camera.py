"""Pinhole camera maths: round trips, Drake conventions, depth images, image-region lifts."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.camera import (
    CameraIntrinsics,
    backproject,
    column_polygon,
    depth_to_points_C,
    invert_pose,
    points_in_image_polygon,
    project,
    region_world_box,
    transform_points,
)


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def _looking_down(height: float) -> np.ndarray:
    """X_WC of a camera at (0, 0, height) looking straight down: z_C = -z_W, x_C = x_W, y_C = -y_W."""
    return _pose(_rot_x(np.pi), np.array([0.0, 0.0, height]))


INTR = CameraIntrinsics(width=64, height=48, fx=50.0, fy=55.0, cx=31.0, cy=24.5)


def test_from_fov_y_matches_drake_camera_info_formula():
    k = CameraIntrinsics.from_fov_y(640, 480, np.pi / 4)
    f = 240.0 / np.tan(np.pi / 8)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [f, f, 319.5, 239.5])
    np.testing.assert_allclose(k.fov_y, np.pi / 4)
    np.testing.assert_allclose(k.K, [[f, 0, 319.5], [0, f, 239.5], [0, 0, 1]])


def test_backprojection_round_trips_pixels():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, INTR.width, 100)
    v = rng.uniform(0, INTR.height, 100)
    z = rng.uniform(0.2, 3.0, 100)
    p_C = backproject(u, v, z, INTR)
    np.testing.assert_allclose(p_C[:, 2], z)
    np.testing.assert_allclose(project(p_C, INTR), np.column_stack([u, v]), atol=1e-9)


def test_principal_point_backprojects_onto_optical_axis_and_axes_follow_drake():
    p = backproject(INTR.cx, INTR.cy, 2.0, INTR)
    np.testing.assert_allclose(p, [[0.0, 0.0, 2.0]])
    # A pixel right of and below the principal point lies at +x_C, +y_C.
    q = backproject(INTR.cx + 10, INTR.cy + 5, 1.0, INTR)[0]
    np.testing.assert_allclose(q, [10 / INTR.fx, 5 / INTR.fy, 1.0])


def test_project_marks_points_behind_camera_as_nan():
    uv = project(np.array([[0.1, 0.0, -1.0], [0.1, 0.0, 1.0]]), INTR)
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()


def test_depth_image_skips_invalid_pixels_and_keeps_pixel_index():
    depth = np.full((INTR.height, INTR.width), 1.5, dtype=np.float32)
    depth[0, 0] = np.inf  # Drake: too far
    depth[0, 1] = 0.0  # too close / no return
    depth[0, 2] = np.nan
    depth[1, 0] = 5.0  # beyond max_depth below
    depth[2, 3] = 0.05  # below min_depth below
    p_C, index = depth_to_points_C(depth[:, :, None], INTR, min_depth=0.1, max_depth=4.0)
    assert len(p_C) == INTR.width * INTR.height - 5
    for skipped in (0, 1, 2, INTR.width, 2 * INTR.width + 3):
        assert skipped not in index
    # Every kept point projects back onto the pixel its index names.
    v, u = np.divmod(index, INTR.width)
    np.testing.assert_allclose(project(p_C, INTR), np.column_stack([u, v]), atol=1e-9)
    np.testing.assert_allclose(p_C[:, 2], 1.5)


def test_depth_image_millimetre_scale():
    depth = np.full((INTR.height, INTR.width), 1200, dtype=np.uint16)
    p_C, _ = depth_to_points_C(depth, INTR, depth_scale=0.001)
    np.testing.assert_allclose(p_C[:, 2], 1.2)


def test_depth_image_shape_mismatch_is_a_clear_error():
    with pytest.raises(ValueError, match="intrinsics are 64x48"):
        depth_to_points_C(np.ones((10, 10)), INTR)


def test_transform_points_and_inverse():
    rng = np.random.default_rng(1)
    R = _rot_x(0.3) @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    X_AB = _pose(R, np.array([0.1, -0.2, 0.3]))
    p_B = rng.normal(size=(20, 3))
    p_A = transform_points(X_AB, p_B)
    np.testing.assert_allclose(p_A, (R @ p_B.T).T + [0.1, -0.2, 0.3])
    np.testing.assert_allclose(transform_points(invert_pose(X_AB), p_A), p_B, atol=1e-12)
    with pytest.raises(ValueError, match="4x4"):
        transform_points(np.eye(3), p_B)


def test_points_in_image_polygon_on_a_downward_camera():
    X_WC = _looking_down(1.0)
    # Square of pixels around the principal point; at depth 1 m (z_W = 0) a pixel is 1/fx m.
    half = 10.0
    square = np.array(
        [[INTR.cx - half, INTR.cy - half], [INTR.cx + half, INTR.cy - half],
         [INTR.cx + half, INTR.cy + half], [INTR.cx - half, INTR.cy + half]]
    )
    p_W = np.array(
        [
            [0.0, 0.0, 0.0],  # on the optical axis: inside
            [0.9 * half / INTR.fx, 0.0, 0.0],  # just inside along x
            [1.1 * half / INTR.fx, 0.0, 0.0],  # just outside along x
            [0.0, 0.9 * half / INTR.fy, 0.0],  # inside along y
            [0.0, 1.1 * half / INTR.fy, 0.0],  # outside along y
            [0.0, 0.0, 2.0],  # behind the camera
        ]
    )
    mask = points_in_image_polygon(p_W, square, INTR, X_WC)
    np.testing.assert_array_equal(mask, [True, True, False, True, False, False])


def test_region_world_box_on_a_known_camera():
    X_WC = _looking_down(1.0)
    polygon = np.array([[INTR.cx - 10, INTR.cy - 5], [INTR.cx + 20, INTR.cy - 5], [INTR.cx + 20, INTR.cy + 15]])
    lo, hi = region_world_box(polygon, INTR, X_WC, z_min_W=0.0, z_max_W=0.5)
    # Camera 1 m above z=0 and 0.5 m above z=0.5. x_W = x_C; y_W = -y_C.
    # The largest footprint is on the floor (depth 1): x in [-10, 20]/fx, y_W in [-15, 5]/fy.
    np.testing.assert_allclose(lo, [-10 / INTR.fx, -15 / INTR.fy, 0.0])
    np.testing.assert_allclose(hi, [20 / INTR.fx, 5 / INTR.fy, 0.5])
    # Every point the camera sees through the polygon between the two heights is in the box.
    rng = np.random.default_rng(2)
    p_W = np.column_stack([rng.uniform(-1, 1, 5000), rng.uniform(-1, 1, 5000), rng.uniform(0, 0.5, 5000)])
    seen = points_in_image_polygon(p_W, polygon, INTR, X_WC)
    assert seen.sum() > 20
    assert np.all((p_W[seen] >= lo - 1e-12) & (p_W[seen] <= hi + 1e-12))


def test_region_world_box_rejects_planes_behind_the_camera():
    with pytest.raises(ValueError, match="does not meet the plane"):
        region_world_box(np.array([[0, 0], [10, 0], [10, 10.0]]), INTR, _looking_down(1.0), 0.0, 2.0)


def test_column_polygon_holds_the_column_under_a_region():
    X_WC = _looking_down(1.0)
    # a region right of the principal point, lifted at depth 0.8 m (z_W = 0.2)
    square = np.array([[41.0, 20.0], [51.0, 20.0], [51.0, 30.0], [41.0, 30.0]])
    footprint, column = column_polygon(square, 0.8, INTR, X_WC, z_min_W=0.0, z_max_W=0.3)
    np.testing.assert_allclose(footprint[0], [(41 - INTR.cx) * 0.8 / INTR.fx, -(20 - INTR.cy) * 0.8 / INTR.fy])
    # every point of the vertical column under the footprint, floor to rim, is in its image ...
    rng = np.random.default_rng(0)
    lo, hi = footprint.min(axis=0), footprint.max(axis=0)
    p_W = np.column_stack([rng.uniform(lo[0], hi[0], 2000), rng.uniform(lo[1], hi[1], 2000),
                           rng.uniform(0.0, 0.3, 2000)])
    assert points_in_image_polygon(p_W, column, INTR, X_WC).all()
    # ... including the side below the footprint's edge nearest the axis, outside the region itself
    side = np.column_stack([np.full(50, lo[0]), np.full(50, (lo[1] + hi[1]) / 2), np.linspace(0, 0.15, 50)])
    assert points_in_image_polygon(side, column, INTR, X_WC).all()
    assert not points_in_image_polygon(side, square, INTR, X_WC).any()
    with pytest.raises(ValueError, match="depth_C must be > 0"):
        column_polygon(square, 0.0, INTR, X_WC, 0.0, 0.3)


def _shapely_inside(poly, x, y):
    import shapely

    shape = shapely.Polygon(poly)
    return shapely.intersects_xy(shape, x, y)


def test_convex_polygons_agree_with_shapely_both_ways_round():
    """The edge-by-edge test of a convex polygon gives shapely's answer, boundary included,
    for rotated rectangles (as a grown grasp rectangle is) and hulls of random points, in
    either corner order."""
    import shapely

    from fvitgrasp.geometry.camera import convex_orientation, points_in_polygon

    rng = np.random.default_rng(3)
    v, u = np.mgrid[0:120, 0:160]
    x, y = u.ravel().astype(float), v.ravel().astype(float)
    polygons = []
    for _ in range(20):
        c, half, th = rng.uniform([40, 30], [120, 90]), rng.uniform(5, 40, size=2), rng.uniform(0, np.pi)
        d1, d2 = half[0] * np.array([np.cos(th), np.sin(th)]), half[1] * np.array([-np.sin(th), np.cos(th)])
        polygons.append(np.array([c - d1 - d2, c + d1 - d2, c + d1 + d2, c - d1 + d2]))
        hull = shapely.convex_hull(shapely.MultiPoint(rng.uniform([0, 0], [160, 120], size=(9, 2))))
        polygons.append(np.asarray(hull.exterior.coords)[:-1])
    polygons.append(np.array([[10.0, 10.0], [50.0, 10.0], [50.0, 40.0], [10.0, 40.0]]))  # pixels on its edges
    n_edge = 0
    for poly in polygons:
        for p in (poly, poly[::-1]):
            assert convex_orientation(p) != 0
            fast, ref = points_in_polygon(p, x, y), _shapely_inside(p, x, y)
            np.testing.assert_array_equal(fast, ref)
        n_edge += int(ref.sum())
    assert convex_orientation(polygons[0]) == -convex_orientation(polygons[0][::-1])
    assert n_edge > 0


def test_non_convex_polygons_go_to_the_general_test():
    """An L shape, a pentagram (its turns all one way, but twice round) and a bow tie are
    not convex: they are tested by shapely, and give its answer."""
    from fvitgrasp.geometry.camera import convex_orientation, points_in_polygon

    ell = np.array([[0, 0], [40, 0], [40, 10], [10, 10], [10, 40], [0, 40]], dtype=float)
    star = np.array([[50 + 40 * np.cos(a), 50 + 40 * np.sin(a)] for a in np.deg2rad(90 + 144 * np.arange(5))])
    bow = np.array([[0, 0], [40, 40], [40, 0], [0, 40]], dtype=float)
    v, u = np.mgrid[0:100, 0:100]
    x, y = u.ravel() + 0.5, v.ravel() + 0.5
    for poly in (ell, star, bow):
        assert convex_orientation(poly) == 0
        np.testing.assert_array_equal(points_in_polygon(poly, x, y), _shapely_inside(poly, x, y))
    assert not points_in_polygon(ell, np.array([25.0]), np.array([25.0]))[0]  # the L's notch
    assert points_in_polygon(ell, np.array([5.0]), np.array([25.0]))[0]
    assert convex_orientation(np.array([[0, 0], [1, 1], [2, 2]], dtype=float)) == 0  # no area
