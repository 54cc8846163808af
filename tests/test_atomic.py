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
