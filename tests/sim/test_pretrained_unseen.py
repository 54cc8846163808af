"""The shipped detector finds the object in scenes it never trained on (needs pydrake)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


_HELD_OUT = """
import json, sys
from fvitgrasp.inference import GraspDetector
GraspDetector.from_pretrained("drake-bin")  # torch / torchvision before the first VTK render
from fvitgrasp.evaluation.evaluate import evaluate
from fvitgrasp.sim.synthetic import SyntheticConfig, generate_dataset
out = sys.argv[1]
generate_dataset(out, 12, SyntheticConfig(seed_offset=int(sys.argv[2]), camera_jitter=0.02, n_looks=8),
                 progress=False)
report = evaluate("drake-bin", out, split="all", progress=False)
result = {k: report[k] for k in ("accuracy", "centre_on_object", "n_images", "per_object")}
# the zoom stage as the hybrid runs it on this CPU: about the object's centre, ONNX Runtime
# fp32 against int8 linears
import numpy as np
from fvitgrasp.data.cornell import CornellDataset
from fvitgrasp.data.images import read_mask
from fvitgrasp.evaluation.evaluate import object_mask_path
from fvitgrasp.geometry.metric import grasp_success
fp32 = GraspDetector.from_pretrained("drake-bin").zoom_stage
fp32.accelerate("onnxruntime")
int8 = GraspDetector.from_pretrained("drake-bin").zoom_stage
int8.accelerate("onnxruntime-int8")
moves, turns, flips = [], [], 0
for scene in CornellDataset(out):
    rgb = scene.load_rgb()
    v, u = np.nonzero(read_mask(object_mask_path(scene)))
    centre = (float(u.mean()), float(v.mean()))
    a, b = fp32.predict(rgb, centre=centre), int8.predict(rgb, centre=centre)
    moves.append(float(np.hypot(*(a.array[0, :2] - b.array[0, :2]))))
    turns.append(abs((float(np.degrees(a.array[0, 2] - b.array[0, 2])) + 90) % 180 - 90))
    flips += bool(grasp_success(a[[0]], scene.positives)[0]) != bool(grasp_success(b[[0]], scene.positives)[0])
result["int8"] = {"median_move_px": float(np.median(moves)), "median_turn_deg": float(np.median(turns)),
                  "max_turn_deg": max(turns), "flips": flips}
print(json.dumps(result))
"""


@pytest.mark.sim
@pytest.mark.slow
def test_shipped_detector_finds_the_object_on_unseen_drops(drake_models, tmp_path):
    """12 scenes (two per object) with drop seeds never trained on (training: 1000-1399,
    held-out set: 5000+); in a fresh process, as torchvision must load before VTK renders.
    On the same scenes, the zoom stage with int8 linears (what ``auto`` runs on a CPU without
    native bf16) predicts what it predicts in fp32."""
    run = subprocess.run([sys.executable, "-c", _HELD_OUT, str(tmp_path / "unseen"), "8000"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["n_images"] >= 10
    assert report["centre_on_object"] >= 0.9, report
    assert len(report["per_object"]) >= 5
    # int8 linears move the zoom stage's rectangles by a fraction of a pixel on such scenes
    # (530 held-out scenes: 0.2 px and 0.1 degree median, the same successes; docs/models.md)
    int8 = report["int8"]
    assert int8["median_move_px"] < 0.5 and int8["median_turn_deg"] < 0.5, int8
    assert int8["max_turn_deg"] < 5 and int8["flips"] <= 1, int8
