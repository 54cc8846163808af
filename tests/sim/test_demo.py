"""The README's first command: ``make demo`` runs one hybrid episode with the shipped
detector, prints its times and writes its pictures; the object ends in the other bin."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.sim
@pytest.mark.slow
def test_make_demo_moves_the_object_with_the_shipped_detector(drake_models, tmp_path):
    venv = REPO / ".venv"
    if not (venv / ".installed").is_file() or Path(sys.prefix).resolve() != venv.resolve():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("under CI the tests run in the project's .venv (make test)")
        pytest.skip("make demo uses the project's .venv; these tests run elsewhere")
    out = tmp_path / "demo"
    run = subprocess.run(["make", "--no-print-directory", "demo", f"OUT={out}"], cwd=REPO,
                         capture_output=True, text=True, timeout=900,
                         env={**os.environ, "FVITGRASP_DRAKE_MODELS": str(drake_models)})
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    for word in ("SUCCESS", "hybrid", "detector", "perception", "grasp search", "motion planning", "start to plan"):
        assert word in run.stdout, word
    (rec,) = json.loads((out / "episodes.json").read_text())
    assert rec["method"] == "hybrid" and rec["success"], rec["reason"]
    assert rec["t_detector_s"] > 0 and rec["n_region_fallbacks"] == 0
    for key in ("rgb", "region", "cloud", "before", "after", "meshcat_html"):
        assert (out / rec["pictures"][key]).stat().st_size > 1000, key
