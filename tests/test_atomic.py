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
