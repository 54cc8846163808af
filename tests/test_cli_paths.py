"""Bad output paths are one-line errors before any work starts."""

from __future__ import annotations

import os

import pytest

from fvitgrasp.cli.main import UserError, main
from fvitgrasp.cli.paths import check_output


def test_check_output_accepts_new_paths_and_creates_nothing(tmp_path):
    assert check_output(tmp_path / "new" / "deeper" / "x.json") == tmp_path / "new" / "deeper" / "x.json"
    assert check_output(tmp_path / "run", "dir") == tmp_path / "run"
    assert check_output(None) is None
    assert list(tmp_path.iterdir()) == []


def test_check_output_names_what_is_wrong(tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    with pytest.raises(UserError, match=r"afile/x.json cannot be created: .*afile is a file"):
        check_output(tmp_path / "afile" / "x.json")
    with pytest.raises(UserError, match=r"adir is a folder; give a file name"):
        check_output(tmp_path / "adir")
    with pytest.raises(UserError, match=r"afile is a file; give a folder"):
        check_output(tmp_path / "afile", "dir")
    monkeypatch.setattr(os, "access", lambda path, mode: False)  # as a user without write permission
    with pytest.raises(UserError, match=r"cannot be written: no write permission in"):
        check_output(tmp_path / "adir" / "x.json")


@pytest.mark.parametrize("argv", [
    ["predict", "drake-bin", "IMAGE", "--out", "{bad}/x.png"],
    ["evaluate", "drake-bin", "--dataset", "DATA", "--out", "{bad}/r.json"],
    ["benchmark", "--quick", "--out", "{bad}/b.json"],
    ["dataset", "show", "DATA", "--out", "{bad}/s.png"],
    ["train", "--dataset", "DATA", "--out", "{bad}/run"],
    ["simulate", "--out", "{bad}/sim"],
    ["simulate", "--generate-dataset", "{bad}/set", "--n-scenes", "2"],
    ["compare", "--trials", "2", "--out", "{bad}/c"],
], ids=lambda a: " ".join(a[:2]))
def test_every_command_refuses_an_output_under_a_file_before_working(tmp_path, capsys, argv):
    bad = tmp_path / "afile"
    bad.write_text("not a folder")
    argv = [a.format(bad=bad) for a in argv]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "Traceback" not in err
    assert err.count("\n") == 1  # one line


def test_an_os_error_during_the_work_is_one_line_with_the_path(monkeypatch, capsys):
    import fvitgrasp.cli.benchmark as bench

    def full_disk(args):
        raise OSError(28, "No space left on device", "/data/run/last.ckpt")

    monkeypatch.setattr(bench, "handle", full_disk)
    assert main(["benchmark", "--quick"]) == 1
    err = capsys.readouterr().err
    assert err == "fvitgrasp benchmark: error: /data/run/last.ckpt: No space left on device\n"


class _BadScenes:
    """A dataset whose second item cannot be read, as a truncated image would be."""

    def __len__(self):
        return 2

    def __getitem__(self, i):
        from fvitgrasp.data.cornell import CornellFormatError

        if i == 1:
            raise CornellFormatError("/data/pcd0102r.png: cannot read image (image file is truncated)")
        return i


def test_a_dataloader_workers_error_is_reported_as_its_file_and_cause():
    import torch

    from fvitgrasp.cli.main import one_line

    loader = torch.utils.data.DataLoader(_BadScenes(), batch_size=1, num_workers=1)
    with pytest.raises(ValueError) as info:
        list(loader)
    assert "Original Traceback" in str(info.value)  # what torch gives
    assert one_line(info.value) == "/data/pcd0102r.png: cannot read image (image file is truncated)"
    assert one_line(ValueError("plain: message")) == "plain: message"
