"""The synthetic dataset: jaw rectangles project as the pinhole model says; two rendered
scenes form a Cornell-layout folder that ``CornellDataset`` reads, whose positive
rectangles sit on the object and are distinct; a rerun resumes without rendering again;
whole-bin drops reach the walls; shards and workers write the same files as one process."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fvitgrasp.geometry.camera import CameraIntrinsics, backproject, transform_points
from fvitgrasp.geometry.gripper import WSG_50
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.sim.synthetic import (
    SyntheticConfig,
    distinct_positives,
    grasp_rect_corners,
    jaw_corners_W,
    parse_shard,
)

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
    with pytest.raises(ValueError, match="max_positives"):
        SyntheticConfig(max_positives=0)
    with pytest.raises(ValueError, match="label_grasps"):
        SyntheticConfig(label_grasps=0)
    with pytest.raises(ValueError, match=r"label_search must be one of \['episode', 'v1'\], found 'v3'"):
        SyntheticConfig(label_search="v3")
    with pytest.raises(ValueError, match="camera_jitter"):
        SyntheticConfig(camera_jitter=-0.1)
    with pytest.raises(ValueError, match="drop must be one of"):
        SyntheticConfig(drop="everywhere")


@pytest.mark.parametrize("spec", ["3/2", "a/b", "1", "-1/4", "2/2"])
def test_bad_shard_spec_says_what_is_expected(spec):
    with pytest.raises(ValueError, match=r"expected i/K .*0 <= i < K"):
        parse_shard(spec)


def test_shard_spec():
    assert parse_shard(None) == (0, 1) and parse_shard("3/4") == (3, 4)


def _rect_corners(cx, cy, theta_deg, w=60.0, h=14.0):
    return GraspRects(np.array([[cx, cy, np.deg2rad(theta_deg), w, h]])).corners()[0]


def test_distinct_positives_drop_near_duplicates_only():
    corners = np.stack([
        _rect_corners(100, 100, 0),
        _rect_corners(103, 100, 5),     # same place, same angle: a duplicate
        _rect_corners(101, 101, 60),    # same place, other angle: kept
        _rect_corners(130, 100, 2),     # other place, same angle: kept
        _rect_corners(100, 100, 179),   # angles wrap at 180 degrees: a duplicate of the first
    ])
    np.testing.assert_array_equal(distinct_positives(corners, 8.0, 15.0, cap=10), [0, 2, 3])
    np.testing.assert_array_equal(distinct_positives(corners, 8.0, 15.0, cap=2), [0, 2])
    assert len(distinct_positives(np.zeros((0, 4, 2)), 8.0, 15.0, cap=3)) == 0


def _footprint_gap(scenario, X_WO) -> float:
    """Smallest distance (m) between the object's collision-box footprint and a wall."""
    from fvitgrasp.sim.models import get_object

    src = scenario.bins[0]
    X_BW = np.linalg.inv(src.X_WB())
    R_BO = X_BW[:3, :3] @ X_WO[:3, :3]
    p_BO = X_BW[:3, :3] @ X_WO[:3, 3] + X_BW[:3, 3]
    half = np.abs(R_BO) @ np.asarray(get_object(scenario.object).half_size)
    return float(np.min(np.asarray(src.inner_size[:2]) / 2 - np.abs(p_BO[:2]) - half[:2]))


def test_whole_bin_drop_poses_fill_the_bin_and_stay_inside():
    import dataclasses

    from fvitgrasp.sim.scenario import Scenario
    from fvitgrasp.sim.station import random_drop_pose

    for name in ("003_cracker_box", "005_tomato_soup_can", "009_gelatin_box"):
        base = Scenario(name, 0)
        whole = dataclasses.replace(base, drop=dataclasses.replace(base.drop, distribution="whole-bin"))
        gaps, offsets = [], []
        for seed in range(200):
            X = random_drop_pose(whole, np.random.default_rng(seed))
            gaps.append(_footprint_gap(whole, X))
            offsets.append(np.abs(X[:2, 3] - whole.bins[0].X_WB()[:2, 3]).max())
            # the first release's centre drop is reproduced draw for draw
            X_c = random_drop_pose(base, np.random.default_rng(seed))
            np.testing.assert_allclose(X_c[:3, :3], X[:3, :3])
            assert np.abs(X_c[:2, 3] - base.bins[0].X_WB()[:2, 3]).max() <= base.drop.xy_range + 1e-12
        assert min(gaps) >= whole.drop.wall_clearance - 1e-9  # starts inside, however turned
        assert np.mean(np.asarray(gaps) < 0.03) > 0.1, name      # and often close to a wall
        assert max(offsets) > 0.1, name                          # far beyond the centre's +-6 cm


@pytest.mark.sim
@pytest.mark.slow
def test_whole_bin_drops_land_objects_near_walls(drake_models):
    import dataclasses

    from fvitgrasp.sim.scenario import Scenario
    from fvitgrasp.sim.station import settle_object

    gaps = []
    for seed in range(8):
        s = Scenario("010_potted_meat_can", 2000 + seed)
        s = dataclasses.replace(s, drop=dataclasses.replace(s.drop, distribution="whole-bin"))
        X_WO = settle_object(s)
        assert X_WO[2, 3] < 0.15, "the object came to rest in the bin"
        gaps.append(_footprint_gap(s, X_WO))
    assert min(gaps) < 0.05, gaps


@pytest.fixture(scope="module")
def generated(drake_models, tmp_path_factory):
    from fvitgrasp.cli.main import main

    out = tmp_path_factory.mktemp("synthetic") / "data"
    args = ["simulate", "--generate-dataset", str(out), "--n-scenes", "2", "--objects", OBJECTS,
            "--camera-jitter", "0"]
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
        assert 3 <= len(scene.positives) <= 24 and len(scene.positives) == info["n_positives"]
        assert len(scene.negatives) == info["n_negatives"]
        # positives are distinct: no two both closer than 8 px and within 15 degrees (less
        # what the files' two decimals can move a pair across either threshold)
        r = scene.positives.array
        d = np.linalg.norm(r[:, None, :2] - r[None, :, :2], axis=2)
        dth = np.abs((r[:, None, 2] - r[None, :, 2] + np.pi / 2) % np.pi - np.pi / 2)
        dup = (d <= 8.0 - 0.02) & (dth <= np.deg2rad(15.0 - 0.1))
        iu = np.triu_indices(len(r), 1)
        assert not np.any(dup[iu]), (d[iu][dup[iu]], np.rad2deg(dth[iu][dup[iu]]))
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
        # ... and into the scene's object mask, which is what evaluate scores against
        from fvitgrasp.data.images import read_mask
        from fvitgrasp.evaluation.evaluate import object_mask_path

        mask = read_mask(object_mask_path(scene))
        assert mask[v, u].all() and 100 < mask.sum() < 0.2 * mask.size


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
    assert main(args + ["--max-positives", "2"]) == 1
    err = capsys.readouterr().err
    assert "manifest.json: written with other settings (max_positives" in err and "Traceback" not in err
    assert main(args + ["--label-grasps", "100"]) == 1
    assert "other settings (label_grasps" in capsys.readouterr().err
    assert main(args + ["--label-search", "v1"]) == 1
    assert "other settings (label_search" in capsys.readouterr().err
    # a manifest written before the settings existed (the best 100 then, by the v1 checks)
    # resumes with those settings, and is refused with today's defaults
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["config"]["label_grasps"] = 100
    del manifest["config"]["label_search"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(args) == 1
    assert "label_grasps, label_search" in capsys.readouterr().err
    del manifest["config"]["label_grasps"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(args + ["--label-grasps", "100", "--label-search", "v1"]) == 0
    assert "resuming: 2 of 2 scenes" in capsys.readouterr().out


@pytest.mark.sim
def test_a_scene_rendered_in_the_cached_context_is_the_one_a_fresh_diagram_renders(drake_models):
    """A worker keeps one context per object and look (a fresh context rendered cold, ~0.4 s
    a scene); the next scene set into it must give the same images and labels as its own
    freshly built diagram, camera jitter included."""
    from fvitgrasp.sim.grasping import GripperCollisionChecker
    from fvitgrasp.sim.scenario import DropSpec, Scenario
    from fvitgrasp.sim.synthetic import _jittered, render_scene, scene_look

    config, look, cache = SyntheticConfig(), scene_look(2), {}
    scenes = [_jittered(Scenario("004_sugar_box", seed, drop=DropSpec(distribution="whole-bin")), 0.02,
                        np.random.default_rng(seed)) for seed in (7400, 7401)]
    checker = GripperCollisionChecker(scenes[0])
    render_scene(scenes[0], checker, config, np.random.default_rng(0), cache, look)
    (_, _, _, context), = cache.values()
    cached = render_scene(scenes[1], checker, config, np.random.default_rng(1), cache, look)
    assert next(iter(cache.values()))[3] is context  # the same context, not a new one
    fresh = render_scene(scenes[1], checker, config, np.random.default_rng(1), None, look)
    np.testing.assert_array_equal(cached.rgb, fresh.rgb)
    np.testing.assert_array_equal(cached.depth, fresh.depth)
    np.testing.assert_array_equal(cached.positives, fresh.positives)
    assert len(fresh.positives) > 0


@pytest.mark.sim
def test_a_flat_cracker_box_is_labelled_by_v1_only(drake_models):
    """Drop seed 5001 leaves the cracker box lying flat, wider than the gripper opens in every
    direction: an episode ends it as ungraspable before any search. v1 labelled the pinches
    its search finds on the box's edges; the episode labeller writes no such scene and says
    why, with the extents."""
    from fvitgrasp.sim.grasping import GripperCollisionChecker
    from fvitgrasp.sim.scenario import DropSpec, Scenario
    from fvitgrasp.sim.synthetic import render_scene

    scenario = Scenario("003_cracker_box", 5001, drop=DropSpec(distribution="whole-bin"))
    checker = GripperCollisionChecker(scenario)
    labels = {name: render_scene(scenario, checker, SyntheticConfig(label_search=name), np.random.default_rng(0))
              for name in ("v1", "episode")}
    assert labels["v1"].info["graspable"] is False and labels["episode"].info["graspable"] is False
    assert len(labels["v1"].positives) > 0 and "skipped" not in labels["v1"].info
    assert len(labels["episode"].positives) == 0
    assert labels["episode"].info["skipped"].startswith("ungraspable: every horizontal width")
    np.testing.assert_array_equal(labels["v1"].rgb, labels["episode"].rgb)  # the same scene


def test_an_interrupted_run_records_what_it_finished_and_a_rerun_renders_the_rest(tmp_path, monkeypatch):
    """The manifest is rewritten every few seconds, not after every scene (a 1 MB file by the
    3600th scene); with that periodic write held off, an interrupted run still records every
    scene it finished, and a scene on disk that the manifest does not list (killed between
    two writes) is rendered again."""
    from fvitgrasp.sim import synthetic as S

    rendered, stop_at = [], [3]

    def fake_render(i):
        if i == stop_at[0]:
            raise KeyboardInterrupt
        rendered.append(i)
        (S._WORKER["out"] / f"pcd{i:04d}r.png").write_bytes(b"png")
        return f"pcd{i:04d}", {"object": "005_tomato_soup_can", "seed": i}

    monkeypatch.setattr(S, "_init_worker", lambda c, o, out: S._WORKER.update(out=Path(out)))
    monkeypatch.setattr(S, "_render_index", fake_render)
    monkeypatch.setattr(S, "MANIFEST_WRITE_PERIOD_S", 3600.0)  # only the write on the way out
    config = SyntheticConfig(objects=("005_tomato_soup_can",))
    with pytest.raises(KeyboardInterrupt):
        S.generate_dataset(tmp_path, 5, config, progress=False)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert sorted(manifest["scenes"]) == ["pcd0000", "pcd0001", "pcd0002"]
    (tmp_path / "pcd0004r.png").write_bytes(b"png")  # on disk, never recorded
    rendered.clear()
    stop_at[0] = None
    done = S.generate_dataset(tmp_path, 5, config, progress=False)
    assert rendered == [3, 4]
    assert sorted(done["scenes"]) == [f"pcd{i:04d}" for i in range(5)]


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.glob("pcd*"))}


@pytest.mark.sim
@pytest.mark.slow
def test_shards_and_workers_write_the_files_of_one_process(drake_models, tmp_path):
    from fvitgrasp.sim.synthetic import generate_dataset, merge_shards

    config = SyntheticConfig(objects=("005_tomato_soup_can", "009_gelatin_box"), camera_jitter=0.02, n_looks=3)
    one = generate_dataset(tmp_path / "one", 4, config, progress=False)
    generate_dataset(tmp_path / "two", 4, config, progress=False, workers=2)
    for i in range(2):
        part = generate_dataset(tmp_path / "shards", 4, config, progress=False, shard=(i, 2))
        assert sorted(part["scenes"]) == [f"pcd{j:04d}" for j in range(i, 4, 2)]  # disjoint halves
    assert not (tmp_path / "shards" / "manifest.json").exists()
    merged = merge_shards(tmp_path / "shards")
    reference = _files(tmp_path / "one")
    assert len(reference) >= 4 * 5
    assert _files(tmp_path / "two") == reference
    assert _files(tmp_path / "shards") == reference
    strip = lambda scenes: {k: {f: v for f, v in info.items() if f != "t_wall_s"} for k, info in scenes.items()}
    assert strip(merged["scenes"]) == strip(one["scenes"]) and merged["config"] == one["config"]
