"""fvitgrasp.atomic: a failed write leaves the old file and no temporary behind."""

from __future__ import annotations

import json

import pytest

from fvitgrasp.atomic import atomic_output, write_json_atomic


def test_json_written_and_replaced(tmp_path):
    path = write_json_atomic(tmp_path / "sub" / "r.json", {"a": 1})
    write_json_atomic(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]


def test_failed_write_keeps_old_content(tmp_path):
    path = tmp_path / "x.png"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output(path) as tmp:
            assert tmp.suffix == ".png" and tmp.parent == tmp_path
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]


def test_write_bytes_atomic_writes_text_and_bytes_readable_by_all(tmp_path):
    from fvitgrasp.atomic import write_bytes_atomic

    text_path = write_bytes_atomic(tmp_path / "a" / "x.txt", "héllo")
    assert text_path.read_text(encoding="utf-8") == "héllo"
    blob_path = write_bytes_atomic(tmp_path / "y.bin", b"\x00\x01")
    assert blob_path.read_bytes() == b"\x00\x01"
    assert (blob_path.stat().st_mode & 0o777) == 0o644  # mkstemp alone would leave 0600
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()]  # no temporary left behind


def test_an_output_folder_takes_one_run_at_a_time(tmp_path):
    from fvitgrasp.atomic import FolderBusy, lock_folder

    first = lock_folder(tmp_path / "out", "simulate")
    with pytest.raises(FolderBusy, match=r"out is in use by fvitgrasp simulate \(pid \d+\)"):
        lock_folder(tmp_path / "out", "compare")
    other = lock_folder(tmp_path / "out", "simulate --generate-dataset", ".other.lock")  # another name: free
    first.close()  # the run ends (or is killed): the folder is free again, no stale lock
    lock_folder(tmp_path / "out", "compare").close()
    other.close()


def test_a_second_simulate_into_a_busy_folder_is_refused_in_one_line(tmp_path, capsys):
    from fvitgrasp.atomic import lock_folder
    from fvitgrasp.cli.main import main

    held = lock_folder(tmp_path / "sim", "simulate")
    try:
        assert main(["simulate", "--trials", "2", "--out", str(tmp_path / "sim")]) == 1
    finally:
        held.close()
    err = capsys.readouterr().err
    assert "is in use by fvitgrasp simulate (pid" in err and err.count("\n") == 1


@pytest.mark.parametrize("command", ["simulate", "compare"])
def test_a_run_that_fails_frees_its_folder_while_its_error_is_still_held(tmp_path, command):
    """The lock is released when the run ends with an error, not when the garbage collector
    gets to the failed call's frame: a traceback kept by a caller (a test's ``pytest.raises``,
    a notebook's last error) keeps that frame and its locals alive."""
    import json

    from fvitgrasp.atomic import lock_folder
    from fvitgrasp.cli.main import build_parser

    out = tmp_path / "run"
    out.mkdir()
    # episodes run with other settings are there: the run refuses them after taking the lock
    (out / "settings_geometric.json").write_text(json.dumps({"method": "geometric", "drop": "elsewhere"}))
    args = build_parser().parse_args([command, "--trials", "2", "--out", str(out)]
                                     + (["--method", "geometric"] if command == "simulate" else []))
    with pytest.raises(ValueError, match="other settings") as failed:
        args.func(args)
    # the error names the folder; ``failed`` keeps it, and the frames its traceback holds, alive below
    assert str(out) in str(failed.value)
    lock_folder(out, "simulate").close()
