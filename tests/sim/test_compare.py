"""``fvitgrasp compare``: both methods on identical seeds, interleaved; the report, its
Markdown table and plot; graspable-only success; paired ratios."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from fvitgrasp.cli.compare import compare_report, markdown_table


def _rec(method, obj, seed, success=True, ungraspable=False, t=0.5, tm=0.2):
    return {"object": obj, "seed": seed, "method": method, "success": success, "ungraspable": ungraspable,
            "reason": "" if success else ("ungraspable: wide" if ungraspable else "object ended in bin1"),
            "t_render_s": 0.04, "t_cloud_s": 0.03, "t_perception_s": 0.08, "t_detector_s": 0.0 if method == "geometric" else 0.02,
            "t_grasp_search_s": tm, "t_method_s": tm + 0.03, "t_method_to_plan_s": tm + 0.02, "t_planning_s": 0.05, "t_start_to_plan_s": t,
            "t_first_render_s": 0.5, "t_wall_s": 5.0, "sim_time_s": 10.0, "t_execution_wall_s": 3.0,
            "n_points_processed": 307200 if method == "geometric" else 3000, "n_cloud_points": 900,
            "n_grasp_candidates": 100, "n_feasible_grasps": 90, "n_region_fallbacks": 0}


def test_report_pairs_the_same_scenes_and_counts_graspable_ones():
    geo = [_rec("geometric", "a", 0, t=0.6, tm=0.3), _rec("geometric", "b", 0, success=False, ungraspable=True, t=0.1),
           _rec("geometric", "a", 1, t=0.8, tm=0.5)]
    hyb = [_rec("hybrid", "a", 0, t=0.3, tm=0.1), _rec("hybrid", "b", 0, success=False, ungraspable=True, t=0.1),
           _rec("hybrid", "a", 1, success=False, t=0.4, tm=0.15)]
    report = compare_report({"geometric": geo, "hybrid": hyb})
    assert report["geometric"]["n_graspable"] == 2 and report["geometric"]["success_rate_graspable"] == 1.0
    assert report["hybrid"]["success_rate_graspable"] == 0.5
    assert report["ratios"]["n_pairs"] == 2  # the ungraspable scene is left out of the ratios
    assert report["ratios"]["t_start_to_plan_s"] == pytest.approx((0.6 + 0.8) / (0.3 + 0.4))
    assert report["ratios"]["t_method_s"] == pytest.approx((0.33 + 0.53) / (0.13 + 0.18))
    assert report["ratios"]["t_method_to_plan_s"] == pytest.approx((0.32 + 0.52) / (0.12 + 0.17))
    table = markdown_table(report)
    assert "| success, graspable episodes | 1.000 (2/2) | 0.500 (1/2) |" in table
    assert "| picks that turned > 20 deg in the pads at the lift (true poses) | 0 | 0 |" in table
    assert "| start to plan (s) | 0.500 | 0.267 | 2.00x |" in table
    assert "| cloud + detector + search, inside start to plan (s) | 0.353 | 0.170 | 2.90x |" in table
    assert "| cloud + detector + search, every pick (s) | 0.363 | 0.180 | 2.77x |" in table
    # the "under 1 s" is per episode: the longest, the hybrid's detector counted in
    assert "| detector + grasp search + planning, the longest episode (s) | 0.550 | 0.270 |  |" in table
    assert "Stopping rule" in table
    # the failed graspable episode is listed with the command that rebuilds its scene; the
    # ungraspable one is not
    assert report["failed_graspable"] == [{"method": "hybrid", "object": "a", "seed": 1,
                                           "reason": "object ended in bin1"}]
    hyb[0]["lift_turns_deg"], hyb[2]["lift_turns_deg"] = [35.0, None], [2.0, 64.0, 19.9]
    table = markdown_table(compare_report({"geometric": geo, "hybrid": hyb}))
    assert "| picks that turned > 20 deg in the pads at the lift (true poses) | 0 | 2 |" in table
    report["rerun"] = "--drop whole-bin"
    table = markdown_table(report)
    assert "`fvitgrasp simulate --object a --seed 1 --method hybrid --drop whole-bin`" in table
    assert "--object b" not in table


def test_rerun_flags_rebuild_the_compared_scene():
    import argparse

    from fvitgrasp.cli.compare import rerun_flags

    args = argparse.Namespace(drop="whole-bin", scenario=None, detector="drake-bin")
    assert rerun_flags(args) == "--drop whole-bin"
    args = argparse.Namespace(drop="centre", scenario="s.yaml", detector="runs/x/best.safetensors")
    assert rerun_flags(args) == "--drop centre --scenario s.yaml --detector runs/x/best.safetensors"


def test_median_ratios_are_not_moved_by_one_slow_episode():
    geo = [_rec("geometric", "a", i, t=t) for i, t in enumerate((0.2, 0.2, 2.0))]
    hyb = [_rec("hybrid", "a", i, t=0.1) for i in range(3)]
    r = compare_report({"geometric": geo, "hybrid": hyb})["ratios"]
    assert r["t_start_to_plan_s"] == pytest.approx(8.0)
    assert r["t_start_to_plan_s_median"] == pytest.approx(2.0)
    assert "of the medians: start to plan 2.00x" in markdown_table(compare_report({"geometric": geo, "hybrid": hyb}))


_SCRIPT = """
import sys
from fvitgrasp.cli.main import main
sys.exit(main(["compare", "--trials", "2", "--objects", "005_tomato_soup_can,009_gelatin_box",
               "--seed", "300", "--out", sys.argv[1]]))
"""


@pytest.mark.sim
@pytest.mark.slow
def test_compare_two_scenes_writes_both_tables_on_identical_seeds(drake_models, tmp_path):
    out = tmp_path / "cmp"
    run = subprocess.run([sys.executable, "-c", _SCRIPT, str(out)], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    episodes = json.loads((out / "episodes.json").read_text())
    by_method = {m: sorted((r["object"], r["seed"]) for r in episodes if r["method"] == m)
                 for m in ("geometric", "hybrid")}
    assert by_method["geometric"] == by_method["hybrid"] == [("005_tomato_soup_can", 300), ("009_gelatin_box", 300)]
    # interleaved: scene 0 geometric first, scene 1 hybrid first
    assert [r["method"] for r in episodes] == ["geometric", "hybrid", "hybrid", "geometric"]
    report = json.loads((out / "compare.json").read_text())
    for m in ("geometric", "hybrid"):
        assert report[m]["n_episodes"] == 2 and "success_rate_graspable" in report[m] and "n_graspable" in report[m]
    assert all(r["t_detector_s"] > 0 for r in episodes if r["method"] == "hybrid")
    # the detector's backend is chosen once, before the first episode (--detector-backend auto:
    # the fastest of those timed on one image), and the report says so
    det = report["detector"]
    assert det["name"] == "drake-bin" and det["backend"] in ("compile", "fast", "onnxruntime", "onnxruntime-int8")
    timed = {k: v for k, v in det["backend_ms"].items() if isinstance(v, float)}
    assert len(timed) >= 2 and det["backend"] == min(timed, key=timed.get) and det["setup_s"] > 0
    assert all(r["t_first_render_s"] > 0 for r in episodes)
    table = (out / "compare.md").read_text()
    assert table.startswith("| per episode (mean) | geometric | hybrid |") and "start to plan" in table
    # the shipped detector's zoom stage, cropped about the object the look found
    assert "Detector drake-bin (its zoom stage drake-bin-zoom alone, cropped about the object's visible centre)" in table
    assert report["detector"]["refiner"] == "drake-bin-zoom" and report["detector"]["zoom_centre"] == "object"
    assert all(r["proposals"][0]["zoom_centre"] is not None for r in episodes if r["method"] == "hybrid")
    assert (out / "compare.png").stat().st_size > 5000
    # a rerun resumes; one with other settings is refused
    again = subprocess.run([sys.executable, "-c", _SCRIPT, str(out)], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "resuming: 4 of 4 episodes" in again.stdout
