"""``simulate --trials``: resuming skips finished episodes; the summary is computed from them."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.sim


def _record(obj: str, seed: int, success: bool, t: float) -> dict:
    return {"object": obj, "seed": seed, "method": "geometric", "success": success,
            "reason": "" if success else "object ended in bin1, not in bin2 (test)",
            "t_perception_s": t, "t_grasp_search_s": t, "t_planning_s": t,
            "t_start_to_plan_s": 3 * t, "t_wall_s": 5 * t, "sim_time_s": 10.0,
            "t_execution_wall_s": t}


def test_trials_resume_skips_done_episodes_and_summarises(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    objs = ["004_sugar_box", "009_gelatin_box"]
    done = [_record(objs[i % 2], i // 2, i != 1, 0.1 * (i + 1)) for i in range(4)]
    (tmp_path / "episodes.json").write_text(json.dumps(done))
    argv = ["simulate", "--trials", "4", "--objects", ",".join(objs), "--out", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "resuming: 4 of 4 episodes already" in out
    episodes = json.loads((tmp_path / "episodes.json").read_text())
    assert episodes == done  # nothing re-run
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["n_episodes"] == 4
    assert summary["success_rate"] == pytest.approx(0.75)
    assert summary["per_object"]["009_gelatin_box"] == {"n": 2, "success_rate": 0.5, "n_graspable": 2,
                                                        "success_rate_graspable": 0.5}
    assert summary["per_object"]["004_sugar_box"]["success_rate"] == 1.0
    assert summary["times"]["t_grasp_search_plus_planning_s"]["max"] == pytest.approx(0.8)
    assert summary["failures"] == {"object ended in bin1, not in bin2": ["009_gelatin_box/seed0"]}
    assert (tmp_path / "summary.png").stat().st_size > 1000


def test_trials_and_object_are_exclusive(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    assert main(["simulate", "--trials", "2", "--object", "004_sugar_box", "--out", str(tmp_path)]) == 1
    assert "either --object" in capsys.readouterr().err


def test_corrupt_episodes_file_is_reported(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    (tmp_path / "episodes.json").write_text("{not json")
    assert main(["simulate", "--trials", "1", "--out", str(tmp_path)]) == 1
    assert "episodes.json: not valid JSON" in capsys.readouterr().err


@pytest.mark.parametrize("record, message", [
    ({"object": "004_sugar_box", "method": "geometric", "success": True}, "record [0] has no 'seed'"),
    ({"object": "004_sugar_box", "seed": "3", "method": "geometric", "success": True},
     "record [0] 'seed' must be int, found '3'"),
    ([1, 2], "record [0] is a list, not an episode record"),
])
def test_hand_edited_episode_records_are_named(drake_models, tmp_path, capsys, record, message):
    from fvitgrasp.cli.main import main

    (tmp_path / "episodes.json").write_text(json.dumps([record]))
    assert main(["simulate", "--trials", "1", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert f"episodes.json: {message}" in err and err.count("\n") == 1


def test_trial_plan_starts_at_the_given_seed():
    from fvitgrasp.cli.simulate import trial_plan

    assert trial_plan(["a", "b"], 5, 7) == [("a", 7), ("b", 7), ("a", 8), ("b", 8), ("a", 9)]
    with pytest.raises(ValueError, match="no objects"):
        trial_plan([], 3)


def test_success_over_graspable_episodes():
    from fvitgrasp.sim.episode import summarize

    rows = [_record("003_cracker_box", 0, False, 0.1) | {"ungraspable": True, "reason": "ungraspable: wide"},
            _record("003_cracker_box", 1, True, 0.1), _record("004_sugar_box", 0, True, 0.1)]
    s = summarize(rows)
    assert s["success_rate"] == pytest.approx(2 / 3) and s["n_graspable"] == 2 and s["success_rate_graspable"] == 1.0
    assert s["per_object"]["003_cracker_box"]["success_rate_graspable"] == 1.0


def test_rerun_with_other_settings_is_refused(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    done = [_record("004_sugar_box", 0, True, 0.1)]
    (tmp_path / "episodes.json").write_text(json.dumps(done))
    argv = ["simulate", "--trials", "1", "--objects", "004_sugar_box", "--out", str(tmp_path)]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(argv + ["--drop", "whole-bin"]) == 1
    err = capsys.readouterr().err
    assert "run with other settings (drop: None there, 'whole-bin' now)" in err
    assert json.loads((tmp_path / "episodes.json").read_text()) == done


def test_objects_without_trials_is_an_error(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    assert main(["simulate", "--objects", "004_sugar_box", "--out", str(tmp_path)]) == 1
    assert "--objects chooses the objects of --trials" in capsys.readouterr().err


def test_other_settings_are_refused_before_the_detector_loads_and_a_refused_run_records_none(
        drake_models, tmp_path, capsys, monkeypatch):
    import fvitgrasp.cli.simulate as simulate
    from fvitgrasp.cli.main import main

    (tmp_path / "settings_hybrid.json").write_text(json.dumps({"method": "hybrid", "drop": "centre"}))

    def no_detector(args, method=None):
        raise AssertionError("the detector was loaded before the settings were checked")

    monkeypatch.setattr(simulate, "_proposer", no_detector)
    argv = ["simulate", "--method", "hybrid", "--object", "004_sugar_box", "--out", str(tmp_path)]
    assert main(argv) == 1
    assert "run with other settings" in capsys.readouterr().err
    monkeypatch.undo()
    # a run refused for its own arguments leaves no settings behind that would refuse the next
    fresh = tmp_path / "fresh"
    assert main(argv[:-1] + [str(fresh), "--region-seeds", "0"]) == 1
    assert "--region-seeds must be >= 1" in capsys.readouterr().err
    assert not (fresh / "settings_hybrid.json").exists()


def test_the_hybrid_records_its_refiner_and_the_geometric_method_refuses_one(drake_models, tmp_path, capsys):
    import argparse

    from fvitgrasp.cli.main import main
    from fvitgrasp.cli.simulate import run_settings

    def args(refiner: str) -> argparse.Namespace:
        return argparse.Namespace(drop=None, scenario=None, detector=None, detector_refiner=refiner,
                                  detector_dtype="fp32", detector_device="cpu", margin_px=12.0,
                                  min_region_points=15, region_seeds=None, zoom_centre="object")

    auto, none = run_settings(args("auto"), "hybrid"), run_settings(args("none"), "hybrid")
    # the zoom stage's crop centre counts only where there is a zoom stage
    assert auto["zoom_centre"] == "object" and none["zoom_centre"] is None
    assert auto["detector"] == none["detector"]  # the same first stage
    assert none["detector_refiner"] is None and len(auto["detector_refiner"]) == 64  # drake-bin-zoom's hash
    assert run_settings(args("drake-bin-zoom"), "hybrid")["detector_refiner"] == auto["detector_refiner"]
    argv = ["simulate", "--object", "004_sugar_box", "--out", str(tmp_path), "--detector-refiner", "none"]
    assert main(argv) == 1
    assert "--detector-refiner only apply to --method hybrid" in capsys.readouterr().err


def test_torch_keeps_one_thread_only_where_every_running_stage_is_on_onnx_runtime():
    from types import SimpleNamespace as NS

    from fvitgrasp.cli.simulate import torch_only_pre_and_post

    ort = NS(backend="onnxruntime-int8", device="cpu", refiner=None)
    fast = NS(backend="fast", device="cpu", refiner=None)
    assert torch_only_pre_and_post(ort, zoom_only=True)
    assert not torch_only_pre_and_post(fast, zoom_only=True)
    assert not torch_only_pre_and_post(NS(backend="onnxruntime", device="cuda:0", refiner=None), zoom_only=True)
    # both stages run: each must be on ONNX Runtime
    assert torch_only_pre_and_post(NS(backend="onnxruntime", device="cpu", refiner=ort), zoom_only=False)
    assert not torch_only_pre_and_post(NS(backend="onnxruntime", device="cpu", refiner=fast), zoom_only=False)
    # the zoom stage alone: the first stage's backend does not matter
    assert torch_only_pre_and_post(ort, zoom_only=True)
