"""Point-cloud crop, voxel downsampling and PCA normals on shapes with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.pointcloud import (
    crop_box,
    estimate_normals,
    estimate_normals_and_curvature,
    voxel_downsample,
)


def test_crop_box_is_inclusive_and_validates():
    p = np.array([[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1.01, 0.5, 0.5], [-0.1, 0, 0]], dtype=float)
    np.testing.assert_array_equal(crop_box(p, [0, 0, 0], [1, 1, 1]), [True, True, True, False, False])
    with pytest.raises(ValueError, match="empty"):
        crop_box(p, [1, 0, 0], [0, 1, 1])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        crop_box(p[:, :2], [0, 0, 0], [1, 1, 1])


def test_voxel_downsample_counts_and_centroids():
    # 4 x 3 x 2 voxels of 1 cm, each holding 5 points at random places inside it.
    rng = np.random.default_rng(0)
    size = 0.01
    cells = np.stack(np.meshgrid(np.arange(4), np.arange(3), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    cells = cells + np.array([-2, 5, 1])  # negative and positive grid coordinates
    offsets = rng.uniform(0.05, 0.95, size=(len(cells), 5, 3))
    p = ((cells[:, None, :] + offsets) * size).reshape(-1, 3)
    colours = rng.integers(0, 256, size=(len(p), 3)).astype(np.uint8)
    order = rng.permutation(len(p))
    p_down, c_down = voxel_downsample(p[order], size, colours[order])
    assert p_down.shape == (24, 3) and c_down.shape == (24, 3) and c_down.dtype == np.uint8
    expected = ((cells[:, None, :] + offsets) * size).mean(axis=1)
    expected_c = np.rint(colours.reshape(24, 5, 3).mean(axis=1)).astype(np.uint8)
    # Outputs are in lexicographic voxel order, as is `cells` (meshgrid "ij").
    np.testing.assert_allclose(p_down, expected, atol=1e-12)
    np.testing.assert_array_equal(c_down, expected_c)


def test_voxel_downsample_without_attributes_returns_the_points_only():
    p = np.array([[0.001, 0.001, 0.001], [0.002, 0.002, 0.002], [0.5, 0.5, 0.5]])
    out = voxel_downsample(p, 0.1)
    assert isinstance(out, np.ndarray) and out.shape == (2, 3)
    np.testing.assert_allclose(out[0], [0.0015, 0.0015, 0.0015])
    with pytest.raises(ValueError, match="voxel_size"):
        voxel_downsample(p, 0.0)
    with pytest.raises(ValueError, match="attribute 0 has 2 rows"):
        voxel_downsample(p, 0.1, np.zeros((2, 3)))


def test_normals_of_a_sampled_plane_point_towards_the_viewpoint():
    rng = np.random.default_rng(1)
    # Tilted plane through (0.3, -0.2, 0.1) with unit normal n.
    n = np.array([0.2, -0.3, 1.0])
    n /= np.linalg.norm(n)
    a = np.cross(n, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    uv = rng.uniform(-0.1, 0.1, size=(2000, 2))
    p = np.array([0.3, -0.2, 0.1]) + uv[:, :1] * a + uv[:, 1:] * b
    p += rng.normal(scale=1e-4, size=p.shape)  # a little sensor noise
    above = estimate_normals(p, k=15, viewpoint_W=np.array([0.3, -0.2, 1.0]))
    below = estimate_normals(p, k=15, viewpoint_W=np.array([0.3, -0.2, -1.0]))
    np.testing.assert_allclose(np.linalg.norm(above, axis=1), 1.0)
    assert np.min(above @ n) > 0.99  # within ~8 degrees everywhere, pointing up at the viewpoint
    assert np.max(below @ n) < -0.99


def test_normals_of_a_sphere_match_the_radial_direction():
    rng = np.random.default_rng(2)
    centre, radius = np.array([0.1, 0.0, 0.3]), 0.05
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = centre + radius * d
    # Viewpoint at the centre: normals point inwards (-d); far outside along each point's
    # radius (one viewpoint per point, as with several cameras): outwards (+d).
    inward = estimate_normals(p, k=12, viewpoint_W=centre)
    outward = estimate_normals(p, k=12, viewpoint_W=centre + 10 * d)
    assert np.median(np.einsum("ij,ij->i", outward, d)) > 0.999
    assert np.min(np.einsum("ij,ij->i", outward, d)) > 0.97
    assert np.max(np.einsum("ij,ij->i", inward, d)) < -0.97


def test_normals_of_a_box_seen_by_two_cameras_face_their_own_camera():
    # Two parallel faces of a thin slab; each seen by the camera on its side.
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.05, 0.05, size=(800, 2))
    top = np.column_stack([xy, np.full(800, 0.02)])
    bottom = np.column_stack([xy, np.full(800, -0.02)])
    p = np.vstack([top, bottom])
    views = np.vstack([np.tile([0, 0, 1.0], (800, 1)), np.tile([0, 0, -1.0], (800, 1))])
    normals = estimate_normals(p, k=10, viewpoint_W=views)
    assert np.all(normals[:800, 2] > 0.99) and np.all(normals[800:, 2] < -0.99)


def test_estimate_normals_validates_input():
    p = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ValueError, match="viewpoint_W"):
        estimate_normals(p, viewpoint_W=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="at least 3 points"):
        estimate_normals(p[:2], viewpoint_W=np.zeros(3))


def test_surface_variation_is_near_zero_on_faces_and_large_on_edges():
    # Two perpendicular faces of a box meeting along the y axis (an edge at x = z = 0).
    g = np.arange(0.001, 0.05, 0.002)
    a, b = np.meshgrid(g, np.arange(-0.025, 0.025, 0.002), indexing="ij")
    top = np.column_stack([-a.ravel(), b.ravel(), np.zeros(a.size)])  # z = 0, x < 0
    side = np.column_stack([np.zeros(a.size), b.ravel(), -a.ravel()])  # x = 0, z < 0
    p = np.vstack([top, side])
    normals, curvature = estimate_normals_and_curvature(p, k=15, viewpoint_W=np.array([0.5, 0.0, 0.5]))
    far = np.maximum(np.abs(p[:, 0]), np.abs(p[:, 2])) > 0.012
    near = np.maximum(np.abs(p[:, 0]), np.abs(p[:, 2])) < 0.002
    assert np.max(curvature[far]) < 1e-6
    assert np.min(curvature[near]) > 0.03
    assert np.all(curvature >= 0) and np.all(curvature <= 1 / 3 + 1e-12)
    # Far from the edge the normals are the faces' own; at the edge PCA bisects them.
    np.testing.assert_allclose(normals[: len(top)][far[: len(top)]], np.tile([0, 0, 1.0], (far[: len(top)].sum(), 1)), atol=1e-9)
    bisector = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    assert np.min(normals[near] @ bisector) > 0.9
    np.testing.assert_allclose(estimate_normals(p, k=15, viewpoint_W=np.array([0.5, 0.0, 0.5])), normals)
