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
print(json.dumps({k: report[k] for k in ("accuracy", "centre_on_object", "n_images", "per_object")}))
"""


@pytest.mark.sim
@pytest.mark.slow
def test_shipped_detector_finds_the_object_on_unseen_drops(drake_models, tmp_path):
    """12 scenes (two per object) with drop seeds never trained on (training: 1000-1399,
    held-out set: 5000+); in a fresh process, as torchvision must load before VTK renders."""
    run = subprocess.run([sys.executable, "-c", _HELD_OUT, str(tmp_path / "unseen"), "8000"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["n_images"] >= 10
    assert report["centre_on_object"] >= 0.9, report
    assert len(report["per_object"]) >= 5
