"""A run folder after a failed write (a full disk, a read-only or vanished folder): what it keeps, how to go on,
and the temporary files a killed process left behind.

Every file of a run is written whole or not at all (``microbot.files.atomic``), so after a failure the folder holds the
last complete checkpoint and every file finished before; :func:`kept` says which, read back from the disk.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from microbot.errors import CheckpointError, WriteError, WriterLost
from microbot.files.atomic import TMP_SUFFIX
from microbot.logging import LoggingError, WriterDied
from microbot.runs.checkpoints import load_checkpoint

F = TypeVar("F", bound=Callable)


def kept(run: Path, frames: int | None) -> str:
    """``kept <run>/checkpoints/latest.pt (12800 frames) and every finished file``, ``frames`` as
    :func:`latest_frames` read them back; or that no checkpoint was complete yet."""
    if frames is None:
        return "no checkpoint was complete yet"
    return f"kept {Path(run) / 'checkpoints' / 'latest.pt'} ({frames} frames) and every finished file"


def resume_hint(run: Path, frames: int | None = None, chain: Path | None = None, recipe: str = "CHAIN") -> str:
    """How to go on once the cause is gone (``WriteError.remedy`` says what to do first): ``--resume`` of the run
    (of its ``chain`` folder, named with the chain's ``recipe``: a chain resumes its first unfinished stage), or,
    without a complete checkpoint (``frames`` None), start again."""
    if chain is not None:
        return f"continue with microbot train {recipe} --resume {chain}"
    if frames is not None:
        return f"continue with microbot train --resume {run}"
    return f"start again (--overwrite for --run-dir {run}: it holds no checkpoint to resume)"


def latest_frames(run: Path) -> int | None:
    """The frames of the run's ``checkpoints/latest.pt``; None if there is none or it cannot be read."""
    latest = Path(run) / "checkpoints" / "latest.pt"
    if not latest.is_file():
        return None
    try:
        return int(load_checkpoint(latest)["state"]["frames"])
    except (CheckpointError, KeyError, TypeError, ValueError):
        return None


def remove_temporaries(run: Path) -> list[Path]:
    """Remove the ``*.tmp`` files of ``microbot.files.atomic`` that a killed process left in ``run`` (its checkpoints,
    results and the rig evaluations' logs in rollouts/, which are written at a temporary name and renamed once
    whole); returns them. Called before a run continues, so the folder holds finished files only."""
    run = Path(run)
    found = [p for folder in (run, run / "checkpoints", run / "rollouts") if folder.is_dir()
             for p in folder.glob(f"*{TMP_SUFFIX}") if p.is_file()]
    for p in found:
        p.unlink(missing_ok=True)
    return found


def as_write_error(e: WriteError | LoggingError) -> WriteError:
    """A failed write of a file (``WriteError``) or of the MCAP log (``LoggingError``, which names its file and
    cause) as a ``WriteError``; a log writer process that died as what it is, a ``WriterLost``."""
    if isinstance(e, WriteError):
        return e
    return WriterLost(str(e)) if isinstance(e, WriterDied) else WriteError(str(e))


def tells_failed_writes(hint: str, kept: str = "every file finished before is kept") -> Callable[[F], F]:
    """Decorate an app's entry point: a failed write in it ends as one ``WriteError`` saying what is kept (unless
    a deeper caller said it already, e.g. a training run's checkpoint) and ``hint``, how to go on (``{0}`` is
    replaced by the call's first argument)."""
    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except (WriteError, LoggingError) as e:
                failed = as_write_error(e)
                raise failed.but(kept=failed.kept or kept, hint=hint.format(*args)) from None
        return wrapped
    return decorate
