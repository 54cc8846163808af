"""Output paths checked before a command does its work, so a bad ``--out`` costs a second,
not the run: one line that names the path and what is wrong with it."""

from __future__ import annotations

import os
from pathlib import Path


def _first_existing(path: Path) -> Path:
    for parent in (path, *path.parents):
        if parent.exists():
            return parent
    return Path(".")


def check_output(path: str | os.PathLike | None, kind: str = "file", flag: str = "--out") -> Path | None:
    """``path`` as a :class:`Path` once it can be written as a ``kind`` (``"file"`` or
    ``"dir"``), else a :class:`~fvitgrasp.cli.main.UserError`: a file asked for where a
    folder is (or the other way round), a parent that is a file, a folder that cannot be
    written. ``None`` passes through (no output asked for). Nothing is created."""
    from fvitgrasp.cli.main import UserError

    if path is None:
        return None
    path = Path(path)
    if kind not in ("file", "dir"):
        raise ValueError(f"kind must be 'file' or 'dir', found {kind!r}")
    if path.exists():
        if kind == "file" and path.is_dir():
            raise UserError(f"{flag} {path} is a folder; give a file name")
        if kind == "dir" and not path.is_dir():
            raise UserError(f"{flag} {path} is a file; give a folder")
    base = _first_existing(path.parent if kind == "file" else path)
    if not base.is_dir():
        raise UserError(f"{flag} {path} cannot be created: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path} cannot be written: no write permission in {base}")
    return path
