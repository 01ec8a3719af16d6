"""``LoggingError`` (and its kinds) and the one sentence it says about a failed file operation."""
from __future__ import annotations

import errno
from pathlib import Path


class LoggingError(RuntimeError):
    """Rollout logging failed (unwritable path, full disk, bad input); the message names the file and cause."""


class LiveViewError(LoggingError):
    """The live view asked for (``--live``) cannot be served (the address is taken, the host unknown): an error
    even where a failed log may only warn (``required=False``)."""


class WriterDied(LoggingError):
    """The background MCAP writer process died or stopped answering (killed, out of memory): not a disk problem;
    the message says how it ended."""


_HINTS = {errno.ENOSPC: " (disk full)", errno.EFBIG: " (file size limit)", errno.EDQUOT: " (quota)"}


def io_message(path: str | Path, cause: BaseException, doing: str = "writing") -> str:
    """``"<doing> MCAP log <path> failed: <reason><hint>"``, e.g. ``... No space left on device (disk full)``."""
    hint = _HINTS.get(getattr(cause, "errno", None), "")
    return f"{doing} MCAP log {path} failed: {getattr(cause, 'strerror', None) or cause}{hint}"
