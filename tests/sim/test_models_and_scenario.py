"""Model catalogue, package map and scenario YAML: the bad-input paths and the round trip."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from fvitgrasp.sim.models import (
    DRAKE_MODELS_ENV,
    check_models_folder,
    get_object,
    object_names,
    required_files,
)
from fvitgrasp.sim.scenario import CameraSpec, Pose, Scenario, ScenarioError

pytestmark = pytest.mark.sim


def test_catalogue_has_the_six_ycb_objects():
    assert object_names() == ["003_cracker_box", "004_sugar_box", "005_tomato_soup_can",
                              "006_mustard_bottle", "009_gelatin_box", "010_potted_meat_can"]
    assert get_object("006_mustard_bottle").body == "base_link_mustard"


def test_unknown_object_lists_the_known_ones():
    with pytest.raises(ValueError) as err:
        get_object("007_tuna_can")
    msg = str(err.value)
    assert "007_tuna_can" in msg
    for name in object_names():
        assert name in msg
    with pytest.raises(ValueError, match="known objects: 003_cracker_box"):
        Scenario("banana", 0)


def test_missing_models_folder_names_the_file(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError, match=str(missing / "package.xml")):
        check_models_folder(missing)


def test_incomplete_models_folder_names_the_missing_file(tmp_path, drake_models_dir):
    (tmp_path / "package.xml").write_text((drake_models_dir / "package.xml").read_text())
    with pytest.raises(FileNotFoundError) as err:
        check_models_folder(tmp_path)
    first_model = required_files()[1]
    assert str(tmp_path / first_model) in str(err.value)
    assert DRAKE_MODELS_ENV in str(err.value)


def test_a_missing_mesh_is_named_with_the_model_that_needs_it(tmp_path, drake_models_dir):
    from fvitgrasp.sim.models import _gltf_files, _package_references

    mesh = "ycb/meshes/006_mustard_bottle_textured.gltf"
    for rel in required_files():
        wanted = [rel] + (_package_references(drake_models_dir / rel) if rel.endswith(".sdf") else [])
        wanted += [str(p.relative_to(drake_models_dir)) for w in wanted if w.endswith(".gltf") and w != mesh
                   for p in _gltf_files(drake_models_dir / w)]
        for f in wanted:
            if f != mesh and not (tmp_path / f).exists():
                (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
                (tmp_path / f).symlink_to(drake_models_dir / f)
    with pytest.raises(FileNotFoundError) as err:
        check_models_folder(tmp_path)
    msg = str(err.value)
    assert DRAKE_MODELS_ENV in msg and "006_mustard_bottle.sdf refers to" in msg and mesh in msg
    check_models_folder(tmp_path, "004_sugar_box")  # the sugar box does not need it


def test_offline_without_a_models_folder_is_one_line_saying_what_to_set(monkeypatch):
    import fvitgrasp.sim.models as models

    class OfflineMap:
        def Contains(self, name):
            return True

        def GetPath(self, name):
            raise RuntimeError("PackageMap: when downloading 'drake_models', the downloader experienced an "
                               "error: All downloads failed:\n\nCandidate https://x failed:\n"
                               "<urlopen error [Errno -2] Name or service not known>\n" * 3)

    monkeypatch.delenv(DRAKE_MODELS_ENV, raising=False)
    monkeypatch.setattr(models, "_DOWNLOADED", set())
    with pytest.raises(FileNotFoundError) as err:
        models.configure_package_map(OfflineMap())
    msg = str(err.value)
    assert "\n" not in msg and f"set {DRAKE_MODELS_ENV}=" in msg and "--models DIR" in msg
    assert "urlopen error [Errno -2] Name or service not known" in msg


def test_complete_models_folder_passes(drake_models_dir):
    assert check_models_folder(drake_models_dir) == drake_models_dir


def test_package_map_points_at_local_folder(drake_models, monkeypatch):
    from pydrake.multibody.parsing import PackageMap

    from fvitgrasp.sim.models import configure_package_map

    pm = configure_package_map(PackageMap())
    assert pm.GetPath("drake_models").rstrip("/") == str(drake_models.resolve())
    monkeypatch.setenv(DRAKE_MODELS_ENV, "/definitely/not/here")
    with pytest.raises(FileNotFoundError, match="/definitely/not/here"):
        configure_package_map(PackageMap())


def test_scenario_yaml_round_trip(tmp_path):
    sc = Scenario("009_gelatin_box", 7, time_step=0.002)
    sc.drop.height = 0.2
    path = tmp_path / "scenario.yaml"
    sc.to_yaml(path)
    back = Scenario.from_yaml(path)
    assert back == sc
    assert back.cameras[0].width == 640 and back.cameras[0].height == 480
    assert back.drop.height == 0.2


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["cameras"][1].update(fovy=30), r"scenario\.cameras\[1\]: unknown key 'fovy'"),
        (lambda d: d.pop("seed"), r"missing required key 'seed'"),
        (lambda d: d["drop"].update(height="high"), r"scenario\.drop\.height: expected a number"),
        (lambda d: d["bins"][0]["pose"].pop("xyz"), r"bins\[0\]\.pose: missing required key 'xyz'"),
        (lambda d: d.update(object="banana"), r"unknown object 'banana'"),
        (lambda d: d["drop"].update(max_settle_time=1.0), r"drop\.max_settle_time must be >= drop\.settle_time"),
        (lambda d: d["drop"].update(rest_speed=0), r"drop\.rest_speed must be a finite number > 0"),
    ],
)
def test_scenario_bad_keys_name_the_path(edit, match):
    data = yaml.safe_load(Scenario("004_sugar_box", 1).to_yaml())
    edit(data)
    with pytest.raises(ValueError, match=match):
        Scenario.from_dict(data)


def test_scenario_file_errors_name_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("object: 004_sugar_box\nseed: 1\ntimestep: 0.001\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: unknown key 'timestep'"):
        Scenario.from_yaml(path)
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        Scenario.from_yaml(tmp_path / "missing.yaml")


def test_camera_looks_at_its_target():
    cam = CameraSpec("c", [1.0, 0.0, 0.8], [0.5, 0.2, 0.0])
    X = cam.X_WC()
    R = X[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    ray = np.array(cam.target) - np.array(cam.position)
    np.testing.assert_allclose(R[:, 2], ray / np.linalg.norm(ray), atol=1e-12)
    assert R[2, 1] < 0  # image "down" (+y_C) points downwards in the world
    assert abs(cam.focal_length() - 240 / np.tan(np.deg2rad(22.5))) < 1e-9


def test_pose_matrix_matches_drake_rpy(pydrake):
    from pydrake.math import RigidTransform, RollPitchYaw

    pose = Pose([0.1, -0.2, 0.3], [10.0, -20.0, 75.0])
    X_drake = RigidTransform(RollPitchYaw(np.deg2rad(pose.rpy_deg)), pose.xyz).GetAsMatrix4()
    np.testing.assert_allclose(pose.matrix(), X_drake, atol=1e-12)


def test_a_raised_bin_has_its_floor_and_rim_where_it_stands():
    from fvitgrasp.sim.scenario import BinSpec

    low = BinSpec("low", Pose([0.0, 0.5, 0.0], [0.0, 0.0, 90.0]))
    high = BinSpec("high", Pose([0.0, 0.5, 0.12], [0.0, 0.0, 90.0]))
    assert low.floor_z_W() == pytest.approx(0.015) and low.rim_z_W() == pytest.approx(0.225)
    # raised 12 cm: both move with it (the carry's lift height counts from the highest rim)
    assert high.floor_z_W() == pytest.approx(0.135) and high.rim_z_W() == pytest.approx(0.345)
