"""Files that a kill or a full disk never leaves half written."""

from __future__ import annotations

import os
from pathlib import Path


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through ``<path>.tmp``, flushed to disk, then renamed over ``path``: a kill at any
    moment leaves the previous file or the new one, never half of one. A failed write (a full disk) removes the
    temporary file and raises the ``OSError``.

    :param path: the file to write
    :param data: its contents (text is written as UTF-8)
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("wb") as file:
            file.write(data.encode() if isinstance(data, str) else data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def fsync_tree(folder: str | Path) -> None:
    """Flush every file under ``folder``, and the folders themselves, to disk (before a rename makes them the ones a
    resumed run trusts: the renames must not reach the disk before the data)."""
    folder = Path(folder)
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            with path.open("rb") as file:
                os.fsync(file.fileno())
    for path in [*sorted(p for p in folder.rglob("*") if p.is_dir()), folder]:
        fsync_dir(path)


def fsync_dir(folder: str | Path) -> None:
    """Flush a folder's entries (renames, new files) to disk; a no-op where the system cannot open a folder."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # Windows cannot open a directory
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
