"""The hybrid method's seed mask: a hand-made predictor (no torch) whose rectangle sits on the
object's projected centre restricts the seeds to that image region; a rectangle beside the
object falls back to the whole cloud; one hybrid episode moves the object to the other bin."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.camera import invert_pose, points_in_image_polygon, project, transform_points
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.sim.hybrid import GraspPredictor, HybridSeedMask, HybridSettings, region_corners
from fvitgrasp.sim.scenario import Scenario

pytestmark = pytest.mark.sim

OBJECT, SEED = "006_mustard_bottle", 3  # the geometric method's verified episode


class FixedPredictor:
    """Returns one known rectangle (or its corners) whatever the image, and counts calls."""

    def __init__(self, rect, as_corners: bool = False):
        self.rects = GraspRects(np.asarray(rect, dtype=float).reshape(1, 5))
        self.as_corners = as_corners
        self.calls = 0

    def predict(self, rgb: np.ndarray):
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
        self.calls += 1
        return self.rects.corners() if self.as_corners else self.rects


def centre_pixel(obs) -> np.ndarray:
    """Pixel of the object cloud's centroid in the observing camera."""
    p_C = transform_points(invert_pose(obs.X_WC), obs.p_W.mean(axis=0, keepdims=True))
    return project(p_C, obs.intrinsics)[0]


@pytest.fixture(scope="module")
def scenario():
    return Scenario(OBJECT, SEED)


@pytest.fixture(scope="module")
def observation(drake_models, scenario):
    from fvitgrasp.sim import perception
    from fvitgrasp.sim.station import build_scene_diagram, settle_object
    from fvitgrasp.sim.synthetic import _Scene

    X_WO = settle_object(scenario)
    diagram, _, _ = build_scene_diagram(scenario, X_WO, include_picture=False)
    obs = perception.observe_bin(_Scene(diagram, scenario), diagram.CreateDefaultContext(), "bin1")
    assert len(obs.p_W) > 200
    return obs


def test_fake_predictor_satisfies_the_protocol():
    assert isinstance(FixedPredictor([0, 0, 0, 10, 5]), GraspPredictor)
    with pytest.raises(TypeError, match="no predict"):
        HybridSeedMask(object(), Scenario(OBJECT, SEED))


def test_region_grows_by_the_margin():
    rects = GraspRects([[100, 50, 0.3, 30, 8]])
    corners = region_corners(rects, HybridSettings(margin_px=5, min_w_px=0, min_h_px=20))
    grown = GraspRects.from_corners(corners)
    np.testing.assert_allclose(grown.array[0], [100, 50, 0.3, 40, 30], atol=1e-9)


@pytest.mark.parametrize("as_corners", [False, True])
def test_seed_mask_is_the_predicted_region(observation, scenario, as_corners):
    u, v = centre_pixel(observation)
    settings = HybridSettings(margin_px=0, min_w_px=0, min_h_px=0, min_points=5)
    predictor = FixedPredictor([u, v, 0.0, 24, 24], as_corners=as_corners)
    seeder = HybridSeedMask(predictor, scenario, settings)
    mask = seeder(observation)
    assert predictor.calls == 1
    assert mask is not None and mask.dtype == bool and mask.shape == (len(observation.p_W),)
    assert 5 <= mask.sum() < 0.8 * len(mask)  # a part of the object, not all of it
    square = np.array([[u - 12, v - 12], [u + 12, v - 12], [u + 12, v + 12], [u - 12, v + 12]])
    in_square = points_in_image_polygon(observation.p_W, square, observation.intrinsics, observation.X_WC)
    np.testing.assert_array_equal(mask, in_square)  # every such point is also in the bin's box
    entry = seeder.log[-1]
    assert entry["fallback"] is False and entry["n_region_points"] == int(mask.sum())
    assert entry["t_predict_s"] >= 0 and len(entry["world_boxes"]) == 1
    lo, hi = np.asarray(entry["world_boxes"][0])
    assert np.all((observation.p_W[mask] >= lo) & (observation.p_W[mask] <= hi))


def test_region_beside_the_object_falls_back_to_the_whole_cloud(observation, scenario):
    u, v = centre_pixel(observation)
    far = [u + 150 if u < 320 else u - 150, v, 0.0, 20, 20]  # on the bin's floor, away from it
    seeder = HybridSeedMask(FixedPredictor(far), scenario, HybridSettings(margin_px=5))
    assert seeder(observation) is None
    entry = seeder.log[-1]
    assert entry["fallback"] is True and entry["n_region_points"] == 0
    assert "whole cloud used" in entry["reason"]


def test_search_seeds_only_inside_the_region(observation, scenario, drake_models):
    """Through ``search_grasps``: every returned candidate was seeded on a masked point."""
    from fvitgrasp.sim.grasping import GripperCollisionChecker, search_grasps

    u, v = centre_pixel(observation)
    seeder = HybridSeedMask(FixedPredictor([u, v, 0.0, 40, 40]), scenario,
                            HybridSettings(margin_px=0, min_points=5))
    mask = seeder(observation)
    assert mask is not None and not mask.all()
    found = search_grasps(observation.p_W, observation.n_W, scenario, "bin1", np.random.default_rng(0),
                          GripperCollisionChecker(scenario), seed_mask=mask)
    assert len(found.grasps) > 0
    assert np.all(mask[found.grasps.seed_index])


@pytest.mark.slow
def test_one_hybrid_episode_moves_the_object_to_the_other_bin(drake_models, scenario, monkeypatch):
    from fvitgrasp.sim.episode import run_episode
    from fvitgrasp.sim.hybrid import summarize_log

    # the rectangle the predictor returns is where the object will rest: found from a
    # first look (the drop is seeded, so the episode sees the same scene)
    from fvitgrasp.sim import perception
    from fvitgrasp.sim.station import build_scene_diagram, settle_object
    from fvitgrasp.sim.synthetic import _Scene

    X_WO = settle_object(scenario)
    diagram, _, _ = build_scene_diagram(scenario, X_WO, include_picture=False)
    obs = perception.observe_bin(_Scene(diagram, scenario), diagram.CreateDefaultContext(), "bin1")
    u, v = centre_pixel(obs)
    seeder = HybridSeedMask(FixedPredictor([u, v, 0.0, 40, 30]), scenario)
    import fvitgrasp.sim.grasping as grasping
    from fvitgrasp.sim.episode import EpisodeOptions

    seen = []
    real_search = grasping.search_grasps

    def recording_search(*args, **kwargs):  # the narrowed search gets the region's settings
        seen.append((kwargs.get("seed_mask") is not None, kwargs.get("settings")))
        return real_search(*args, **kwargs)

    region = grasping.GraspSearchSettings(n_seeds=40)
    monkeypatch.setattr(grasping, "search_grasps", recording_search)
    rec = run_episode(scenario, "hybrid", seed_mask_fn=seeder, options=EpisodeOptions(region_search=region))
    assert seen and all(masked and settings is region for masked, settings in seen)
    assert rec.method == "hybrid"
    assert rec.success, rec.reason
    assert (rec.source_bin, rec.target_bin) == ("bin1", "bin2")
    log = summarize_log(seeder.log)
    assert log["n_predictions"] == rec.n_attempts and log["n_fallbacks"] == 0
    assert rec.t_grasp_search_s >= log["t_predict_s"] + log["t_region_s"]


@pytest.mark.slow
def test_region_without_a_feasible_grasp_falls_back_to_the_whole_cloud(drake_models, scenario):
    """A seed mask that selects nothing gives no grasp; the episode then searches the whole
    cloud (``n_region_fallbacks``) and still moves the object."""
    from fvitgrasp.sim.episode import run_episode

    calls = []

    def nothing(obs):
        calls.append(len(obs.p_W))
        return np.zeros(len(obs.p_W), dtype=bool)

    rec = run_episode(scenario, "hybrid", seed_mask_fn=nothing)
    assert calls and rec.n_region_fallbacks == len(calls)
    assert rec.success, rec.reason


def test_sim_modules_do_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, fvitgrasp.sim.hybrid, fvitgrasp.sim.synthetic, fvitgrasp.sim.episode; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_cli_hybrid_needs_a_detector(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    assert main(["simulate", "--method", "hybrid", "--out", str(tmp_path)]) == 1
    assert "--method hybrid needs --detector CKPT" in capsys.readouterr().err
    assert main(["simulate", "--detector", str(tmp_path / "x.safetensors"), "--out", str(tmp_path)]) == 1
    assert "--detector is only used with --method hybrid" in capsys.readouterr().err
    assert main(["simulate", "--region-seeds", "30", "--out", str(tmp_path)]) == 1
    assert "--region-seeds is only used with --method hybrid" in capsys.readouterr().err


_CLI_SCRIPT = """
import sys, torch
from fvitgrasp.cli.main import main
from fvitgrasp.geometry.rects import GraspRects
from fvitgrasp.models.checkpoint_io import save_checkpoint
from fvitgrasp.models.encoding import encode_targets, input_affine
from fvitgrasp.models.registry import create_model
u, v, tmp, obj, seed = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
img, crop, head = 64, 360, "rect_cossin"
rect = GraspRects([[u, v, 0.0, 40, 20]]).transformed(input_affine((640, 480), img, crop))
target = encode_targets(rect, head, (img, img))[0]
model = create_model("fvit_grasp_tiny", head_type=head, img_size=img)
with torch.no_grad():
    model.head.mlp[-1].weight.zero_()
    model.head.mlp[-1].bias.copy_(torch.as_tensor(target))
ckpt = save_checkpoint(tmp + "/fixed.safetensors", model, {"head_type": head, "img_size": img, "crop_size": crop})
sys.exit(main(["simulate", "--method", "hybrid", "--detector", str(ckpt), "--object", obj, "--seed", seed,
               "--no-pictures", "--no-meshcat", "--out", tmp + "/hybrid"]))
"""


@pytest.mark.slow
def test_cli_hybrid_episode_with_a_detector_checkpoint(drake_models, scenario, observation, tmp_path):
    """``simulate --method hybrid --detector CKPT``: a tiny network whose output is fixed to
    a rectangle on the object (bias only), loaded through ``GraspDetector`` by the CLI.

    Run in a fresh process: importing torchvision (its triton import) after VTK has rendered
    in the same process crashes (both bring an LLVM); the CLI loads the detector before it
    renders, which is safe, but this test process has rendered already."""
    import json
    import subprocess
    import sys

    pytest.importorskip("torch")
    u, v = centre_pixel(observation)
    run = subprocess.run([sys.executable, "-c", _CLI_SCRIPT, str(u), str(v), str(tmp_path), OBJECT, str(SEED)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    (rec,) = json.loads((tmp_path / "hybrid" / "episodes.json").read_text())
    assert rec["method"] == "hybrid" and rec["success"] is True, rec["reason"]
    assert rec["hybrid"]["n_predictions"] >= 1 and rec["hybrid"]["n_fallbacks"] == 0
    np.testing.assert_allclose(rec["hybrid"]["calls"][0]["rect"][:2], [u, v], atol=1.0)
    summary = json.loads((tmp_path / "hybrid" / "summary_hybrid.json").read_text())
    assert summary["n_episodes"] == 1 and summary["hybrid"]["n_fallbacks"] == 0
