"""Files written whole or not at all, and a failed write said in one line.

Every file of a run (checkpoints, ``summary.json``, ``eval.json``, figures, reports) is written here: the bytes go to
``<name>.tmp`` beside the file, are flushed to the disk (``fsync``), and the temporary file is renamed over the
file, so a reader sees the old version or the new one, never half of one (``move_into_place`` does the last steps for
a file another process wrote there, e.g. a rig evaluation's MCAP log). A write that fails (a full disk, a
read-only or vanished folder, a quota) removes its temporary file, leaves the old version as it was and raises a
:class:`~microbot.errors.WriteError` that names the file and the cause.
"""
from __future__ import annotations

import errno
import os
from contextlib import suppress
from pathlib import Path

from microbot.errors import WriteError

TMP_SUFFIX = ".tmp"
_HINTS = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
          errno.EROFS: "read-only file system", errno.EFBIG: "file too large (a file size limit)",
          errno.EACCES: "permission denied", errno.EPERM: "permission denied"}


def reason(err: BaseException, path: str | Path | None = None) -> str:
    """The cause of a failed file operation in words: ``no space left on device``, ``read-only file system``,
    ``the folder ... no longer exists``; else the error's own text."""
    code = getattr(err, "errno", None)
    if code == errno.ENOENT and path is not None and not Path(path).parent.is_dir():
        gone = Path(path).parent
        while not gone.parent.is_dir() and gone.parent != gone:
            gone = gone.parent  # the folder that vanished, not only its missing sub-folder
        return f"the folder {gone} no longer exists"
    if code in _HINTS:
        return _HINTS[code]
    text = getattr(err, "strerror", None) or str(err) or type(err).__name__
    return text[:1].lower() + text[1:]


def write_error(path: str | Path, err: BaseException) -> WriteError:
    """The one-line error for a failed write of ``path``."""
    return WriteError(f"cannot write {path}: {reason(err, path)}")


def temporary(path: str | Path) -> Path:
    """Where ``path`` is written before it is renamed into place."""
    path = Path(path)
    return path.with_name(path.name + TMP_SUFFIX)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` (bytes) to ``path`` atomically and durably; a WriteError if it cannot be done, with the old
    ``path`` untouched and no temporary file left."""
    path = Path(path)
    tmp = temporary(path)
    try:
        _put(tmp, data)
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise write_error(path, e) from None
    except BaseException:
        _remove(tmp)
        raise
    _sync_folder(path.parent)


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically, as :func:`write_bytes`."""
    write_bytes(path, text.encode("utf-8"))


def move_into_place(tmp: str | Path, path: str | Path) -> None:
    """Rename ``tmp``, a file written whole by someone else (e.g. an MCAP log's writer process, at
    ``temporary(path)``), over ``path``: flushed to the disk first, so ``path`` holds the old file or the new one,
    never half of one. A WriteError if it cannot be done, with ``path`` untouched."""
    tmp, path = Path(tmp), Path(path)
    try:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as e:
        raise write_error(path, e) from None
    _sync_folder(path.parent)


def _put(tmp: Path, data: bytes) -> None:
    """Every byte of ``data`` into ``tmp`` (created or truncated), on the disk when this returns."""
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _remove(tmp: Path) -> None:
    with suppress(OSError):
        tmp.unlink(missing_ok=True)


def _sync_folder(folder: Path) -> None:
    """Make the rename durable (a crash after it keeps the new file); file systems that cannot do it are fine."""
    with suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
