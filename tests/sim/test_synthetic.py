"""The synthetic dataset: jaw rectangles project as the pinhole model says; two rendered
scenes form a Cornell-layout folder that ``CornellDataset`` reads, whose positive
rectangles sit on the object; a rerun resumes without rendering again."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fvitgrasp.geometry.camera import CameraIntrinsics, backproject, transform_points
from fvitgrasp.geometry.gripper import WSG_50
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.sim.synthetic import SyntheticConfig, grasp_rect_corners, jaw_corners_W

OBJECTS = "004_sugar_box,005_tomato_soup_can"  # both have feasible grasps at seed 1000


def test_jaw_rectangle_of_a_known_grasp_projects_to_its_pixel_size():
    # gripper frame G at the world origin, turned so that the approach y_G points down -z_W,
    # closing axis x_G = x_W; camera 1 m above, looking straight down (z_C = -z_W)
    X_WG = np.eye(4)
    X_WG[:3, :3] = np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    width, margin = 0.05, 0.01
    corners_W = jaw_corners_W(X_WG, width, WSG_50, jaw_margin=margin)[0]
    y_pad = WSG_50.finger_tip_y - WSG_50.contact_length / 2
    np.testing.assert_allclose(corners_W.mean(axis=0), [0, 0, -y_pad], atol=1e-12)
    np.testing.assert_allclose(corners_W[1] - corners_W[0], [width + 2 * margin, 0, 0], atol=1e-12)
    np.testing.assert_allclose(corners_W[2] - corners_W[1], [0, WSG_50.finger_size[2], 0], atol=1e-12)

    K = CameraIntrinsics.from_fov_y(640, 480, np.deg2rad(45))
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.diag([1.0, -1.0, -1.0])
    X_WC[:3, 3] = [0, 0, 1.0]
    uv = grasp_rect_corners(X_WG, width, K, X_WC, WSG_50, jaw_margin=margin)
    rect = GraspRects.from_corners(uv)
    z = 1.0 + y_pad  # depth of the jaw plane below the camera
    np.testing.assert_allclose(rect.centers[0], [K.cx, K.cy], atol=1e-9)
    np.testing.assert_allclose(rect.w[0], K.fx * (width + 2 * margin) / z, rtol=1e-9)
    np.testing.assert_allclose(rect.h[0], K.fx * WSG_50.finger_size[2] / z, rtol=1e-9)
    assert abs(rect.theta[0]) < 1e-9  # closing along x_W = +u in this image
    # a wide object is capped at the fully open pads' gap
    wide = GraspRects.from_corners(grasp_rect_corners(X_WG, 0.5, K, X_WC, WSG_50, jaw_margin=margin))
    np.testing.assert_allclose(wide.w[0], K.fx * WSG_50.pad_gap() / z, rtol=1e-9)


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="top_k"):
        SyntheticConfig(top_k=0)
    with pytest.raises(ValueError, match="camera_jitter"):
        SyntheticConfig(camera_jitter=-0.1)


@pytest.fixture(scope="module")
def generated(drake_models, tmp_path_factory):
    from fvitgrasp.cli.main import main

    out = tmp_path_factory.mktemp("synthetic") / "data"
    args = ["simulate", "--generate-dataset", str(out), "--n-scenes", "2", "--objects", OBJECTS]
    assert main(args) == 0
    return out, args


@pytest.mark.sim
def test_generated_scenes_load_as_cornell(generated):
    from fvitgrasp.data.cornell import CornellDataset

    out, _ = generated
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["scenes"]) == ["pcd0000", "pcd0001"]
    ds = CornellDataset(out)
    assert len(ds) == 2
    for i, (stem, info) in enumerate(sorted(manifest["scenes"].items())):
        scene = ds[i]
        assert scene.scene_id.endswith(stem[3:])
        assert info["object"] == OBJECTS.split(",")[i] and info["seed"] == 1000
        rgb, depth = scene.load_rgb(), scene.load_depth()
        assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8 and rgb.std() > 5
        assert depth.shape == (480, 640) and depth.dtype == np.float32
        assert 1 <= len(scene.positives) <= 5 and len(scene.positives) == info["n_positives"]
        assert len(scene.negatives) == info["n_negatives"]
        # first edge = closing direction: widths are the opening, heights the finger width
        assert np.all(scene.positives.w > scene.positives.h)


@pytest.mark.sim
def test_positive_rectangles_lie_on_the_object(generated):
    """Each positive's centre pixel back-projects (through the saved depth) onto the object:
    inside the bin above its floor, within 1.5 cm of the object's cloud."""
    from scipy.spatial import cKDTree

    from fvitgrasp.data.cornell import CornellDataset
    from fvitgrasp.sim.perception import CloudSettings, bin_interior_box, cloud_from_depth, intrinsics_of
    from fvitgrasp.sim.scenario import Scenario

    out, _ = generated
    scenario = Scenario("004_sugar_box", 0)
    cam = scenario.camera_for_bin("bin1")
    K, X_WC = intrinsics_of(cam), cam.X_WC()
    lo, hi = bin_interior_box(scenario.bin("bin1"), 0.008, 0.004)
    for scene in CornellDataset(out):
        depth = scene.load_depth()
        p_W, _, _ = cloud_from_depth(depth, K, X_WC, lo, hi, CloudSettings(), tuple(cam.depth_range))
        assert len(p_W) > 100
        u, v = np.round(scene.positives.centers).astype(int).T
        q_W = transform_points(X_WC, backproject(u, v, depth[v, u], K))
        assert np.all((q_W >= lo) & (q_W <= hi)), q_W
        dist, _ = cKDTree(p_W).query(q_W)
        assert np.all(dist < 0.015), dist


@pytest.mark.sim
def test_rerun_resumes_without_rendering(generated, capsys):
    from fvitgrasp.cli.main import main

    out, args = generated
    stamps = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(args) == 0
    assert "resuming: 2 of 2 scenes" in capsys.readouterr().out
    for p in out.glob("pcd*"):
        assert p.stat().st_mtime_ns == stamps[p.name], p.name
    # other settings in the same folder are refused in one line naming the manifest
    assert main(args + ["--top-k", "2"]) == 1
    err = capsys.readouterr().err
    assert "manifest.json: written with different settings" in err and "Traceback" not in err
