"""Atomic file writes: write a temporary file in the target's folder, then ``os.replace``.

A reader (or a crash) never sees a half-written report, figure or config: the file either
has its old content or its complete new one. Standard library only, so every layer may use
it.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["atomic_output", "write_bytes_atomic", "write_json_atomic"]


@contextmanager
def atomic_output(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``.

    The temporary name ends in ``suffix`` (default: ``path``'s own suffix, so writers that
    choose a format by extension, such as Pillow's ``save``, still work). The parent folder
    is created. On any exception the temporary file is removed and ``path`` is untouched.
    The result is readable by everyone (0644), like a file written with ``open``, not
    private as ``mkstemp`` makes its files.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp"
    )
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (text is UTF-8 encoded) to ``path`` atomically, flushed to disk
    before the rename; returns ``path``."""
    path = Path(path)
    blob = data.encode() if isinstance(data, str) else data
    with atomic_output(path, suffix=".tmp") as tmp:
        with open(tmp, "wb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_json_atomic(path: str | Path, data: Any, indent: int = 2) -> Path:
    """Write ``data`` as JSON to ``path`` atomically; returns ``path``."""
    return write_bytes_atomic(path, json.dumps(data, indent=indent) + "\n")


def write_figure_atomic(path: str | Path, fig: Any, **savefig_kwargs: Any) -> Path:
    """Render a matplotlib figure as PNG (``dpi=110`` unless given) and write it to ``path``
    atomically; returns ``path``. The figure stays open (the caller closes it)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **{"dpi": 110, **savefig_kwargs})
    return write_bytes_atomic(path, buf.getvalue())


class FolderBusy(RuntimeError):
    """Another process holds the output folder's lock."""


LOCK_NAME = ".fvitgrasp.lock"


def lock_folder(folder: str | Path, what: str = "run", name: str = LOCK_NAME):
    """Take the exclusive lock of an output folder (``folder/name``, created) or raise
    :class:`FolderBusy` naming the process that holds it.

    Two runs into one folder would each rewrite its records from what they loaded, the last
    writer winning. Keep the returned file open for as long as the folder is written; the
    lock ends when it is closed or the process ends, however it ends (``flock``), so a
    killed run never leaves a stale lock behind."""
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    handle = open(folder / name, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise FolderBusy(f"{folder} is in use by {holder}; wait for it to finish or choose another "
                         "output folder") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"fvitgrasp {what} (pid {os.getpid()})\n")
    handle.flush()
    return handle
