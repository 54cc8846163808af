"""Tests of ``fvitgrasp dataset show`` and ``fvitgrasp dataset stats``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from fvitgrasp.cli.main import main


def test_show_on_the_sample_draws_positives_green(cornell_sample_dir, tmp_path, capsys):
    out = tmp_path / "x.png"
    assert main(["dataset", "show", str(cornell_sample_dir), "--index", "3", "--out", str(out)]) == 0
    assert "pcd0103: 4 positive, 3 negative" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.size == (640, 480) and im.mode == "RGB"
        drawn = np.asarray(im)
    original = np.asarray(Image.open(cornell_sample_dir / "pcd0103r.png").convert("RGB"))
    changed = np.any(drawn != original, axis=2)
    assert 0 < changed.mean() < 0.2
    green = (drawn[..., 0] == 0) & (drawn[..., 1] == 255) & (drawn[..., 2] == 0)
    red = (drawn[..., 0] == 255) & (drawn[..., 1] == 0) & (drawn[..., 2] == 0)
    assert green.sum() > 50 and red.sum() > 20
    assert not list(tmp_path.glob(".x.png*"))  # no temporary file left


def test_show_by_scene_id(cornell_sample_dir, tmp_path, capsys):
    out = tmp_path / "y.png"
    assert main(["dataset", "show", str(cornell_sample_dir), "--scene", "pcd0108", "--out", str(out)]) == 0
    assert "pcd0108:" in capsys.readouterr().out  # that scene, not the first one
    original = np.asarray(Image.open(cornell_sample_dir / "pcd0108r.png").convert("RGB"))
    with Image.open(out) as im:
        drawn = np.asarray(im.convert("RGB"))
    assert drawn.shape == original.shape and 0 < np.any(drawn != original, axis=2).mean() < 0.2


def test_stats_text_and_json(cornell_sample_dir, capsys):
    assert main(["dataset", "stats", str(cornell_sample_dir)]) == 0
    text = capsys.readouterr().out
    assert "images:                  10" in text
    assert "positive rectangles:     44" in text
    assert "negative rectangles:     28" in text
    assert "dropped NaN rectangles:  0" in text
    assert main(["dataset", "stats", str(cornell_sample_dir), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert (stats["images"], stats["positives"], stats["negatives"], stats["dropped_nan_rectangles"]) == (10, 44, 28, 0)


def test_stats_reports_dropped_nan_and_warns(tmp_path, cornell, capsys):
    cornell.write_scene(tmp_path, 100, positives=cornell.RECT_A + cornell.NAN_RECT)
    cornell.write_scene(tmp_path, 101)
    assert main(["dataset", "stats", str(tmp_path), "--json"]) == 0
    captured = capsys.readouterr()
    stats = json.loads(captured.out)
    assert (stats["images"], stats["positives"], stats["negatives"], stats["dropped_nan_rectangles"]) == (2, 3, 2, 1)
    assert "warning:" in captured.err and "pcd0100cpos.txt line 5" in captured.err


def test_show_on_a_generated_foldered_dataset(tmp_path, cornell):
    cornell.write_scene(tmp_path / "ds" / "01", 100, size=(90, 70))
    out = tmp_path / "z.png"
    assert main(["dataset", "show", str(tmp_path / "ds"), "--out", str(out)]) == 0
    with Image.open(out) as im:
        assert im.size == (90, 70)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["dataset", "stats", "{tmp}/missing"], "missing: dataset folder not found"),
        (["dataset", "show", "{ds}", "--index", "5", "--out", "{tmp}/o.png"], "--index 5 out of range"),
        (["dataset", "show", "{ds}", "--scene", "pcd0999", "--out", "{tmp}/o.png"], "pcd0999"),
        (["dataset", "show", "{ds}", "--out", "{tmp}/nodir/o.png"], "does not exist"),
        (["dataset", "stats", "{bad}"], "pcd0100cpos.txt, line 3"),
    ],
)
def test_errors_are_one_line_messages(tmp_path, cornell, capsys, argv, words):
    cornell.write_scene(tmp_path / "ds", 100)
    cornell.write_scene(tmp_path / "bad", 100, positives=["1 2", "3 4", "five 6", "7 8"])
    argv = [a.format(tmp=tmp_path, ds=tmp_path / "ds", bad=tmp_path / "bad") for a in argv]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("fvitgrasp dataset: error:") and words in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_help_lists_the_actions(capsys):
    with pytest.raises(SystemExit) as info:
        main(["dataset", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "show" in out and "stats" in out


def test_show_format_follows_the_extension(cornell_sample_dir, tmp_path, capsys):
    from PIL import Image

    from fvitgrasp.cli.main import main

    assert main(["dataset", "show", str(cornell_sample_dir), "--out", str(tmp_path / "x.jpg")]) == 0
    assert Image.open(tmp_path / "x.jpg").format == "JPEG"
    assert main(["dataset", "show", str(cornell_sample_dir), "--out", str(tmp_path / "x.xyz")]) == 1
    assert "cannot write this image format" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.jpg"]  # no temporary left behind
