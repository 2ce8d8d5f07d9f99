"""Atomic file writes: a reader sees the old file or the complete new one, never a partial write.

Every writer goes to a temporary file in the target's folder (same file system), which is flushed to
disk (``fsync``) and then renamed onto the target with :func:`os.replace` (atomic on POSIX and
Windows); the folder entry is synced too where the platform allows it. On any error the temporary
file is deleted and the target is left as it was.

* :func:`atomic_write_bytes`, :func:`atomic_write_text`, :func:`atomic_write_json` write data;
* :func:`atomic_path` yields the temporary path for writers that take a path (``torch.save``,
  ``savefig``, ...): the temporary name ends with the target's suffix, so writers that pick a format
  from it keep working.

This module does not import torch.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _reserve_temporary(target: Path) -> Path:
    """Create an empty, new file next to ``target`` (permissions as an ordinary write gives them:
    0o666 less the umask) and return its path."""
    while True:
        candidate = target.with_name(f".{target.stem}.{secrets.token_hex(6)}.tmp{target.suffix}")
        try:
            os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return candidate


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    """Persist the folder entry of a rename (POSIX); file systems that cannot sync a folder are skipped."""
    if os.name == "nt":
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path in ``path``'s folder for a writer; on a normal exit it is synced and renamed
    onto ``path``, on an error it is deleted (``path`` is untouched either way until the rename).

    The folder must exist. Example::

        with atomic_path("out/model.pt") as tmp:
            torch.save(state, tmp)
    """
    target = Path(path)
    temporary = _reserve_temporary(target)
    try:
        yield temporary
        _fsync_file(temporary)
        os.replace(temporary, target)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_folder(target.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as temporary, open(temporary, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (no newline translation)."""
    atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path: str | os.PathLike, obj: Any, **dumps_kwargs: Any) -> None:
    """Write ``json.dumps(obj, **dumps_kwargs)`` to ``path`` atomically (UTF-8)."""
    atomic_write_text(path, json.dumps(obj, **dumps_kwargs))
