"""One complete seeded episode, through the CLI: the object ends in the other bin."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.sim

OBJECT, SEED = "006_mustard_bottle", 3  # verified: picked from bin1, placed in bin2


@pytest.mark.slow
def test_one_episode_moves_the_object_to_the_other_bin(drake_models, tmp_path):
    from fvitgrasp.cli.main import main

    out = tmp_path / "episode"
    assert main(["simulate", "--object", OBJECT, "--seed", str(SEED), "--out", str(out)]) == 0
    episodes = json.loads((out / "episodes.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert len(episodes) == 1
    rec = episodes[0]
    assert rec["object"] == OBJECT and rec["seed"] == SEED and rec["method"] == "geometric"
    assert rec["success"] is True, rec["reason"]
    assert (rec["source_bin"], rec["target_bin"]) == ("bin1", "bin2")
    assert summary["n_episodes"] == 1 and summary["success_rate"] == 1.0
    for key in ("t_perception_s", "t_grasp_search_s", "t_planning_s", "t_start_to_plan_s", "t_wall_s"):
        assert rec[key] > 0
    assert rec["t_start_to_plan_s"] >= rec["t_perception_s"] + rec["t_grasp_search_s"] + rec["t_planning_s"]
    # the object's final position lies inside bin2's interior (bin2 centre at (0, -0.58))
    x, y, z = (row[3] for row in rec["X_WO_final"][:3])
    assert abs(x) < 0.195 and abs(y + 0.58) < 0.265 and 0.015 < z < 0.225
    for key in ("rgb", "depth", "cloud", "before", "during", "after", "meshcat_html"):
        assert (out / rec["pictures"][key]).stat().st_size > 1000, key
    html = (out / rec["pictures"]["meshcat_html"]).read_text()
    assert "<html" in html.lower() and "meshcat" in html.lower()


def test_unknown_object_on_the_command_line(drake_models, tmp_path, capsys):
    from fvitgrasp.cli.main import main

    assert main(["simulate", "--object", "banana", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "unknown object 'banana'" in err and "006_mustard_bottle" in err
