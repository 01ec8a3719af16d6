"""Where commands read and write, with nothing heavier than ``pathlib`` (the command line checks its arguments with
these before it imports torch): the logs root, what makes a folder a run, a run's checkpoint file, a new stamped
output folder, and whether a folder may take a command's outputs.

The rule every command follows: it writes into one folder, a new ``<logs root>/<what>-<name>-<time>`` unless
``--out`` names one, and prints it first. A run folder's record (config, summary, evaluation, checkpoints) is written
only by the training that made it; nothing already in an output folder is replaced without ``--overwrite``.
"""
from __future__ import annotations

import os
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

from microbot.errors import CheckpointError, RunDirError

LOGS_ENV = "MICROBOT_LOGS"
CHECKPOINTS = "checkpoints"
CHECKPOINT_NAMES = ("final.pt", "latest.pt")  # the one a run folder stands for: the first there


def logs_root() -> Path:
    """``$MICROBOT_LOGS`` if set, else ``./logs`` of the working directory (a RunDirError if it is a file)."""
    root = Path(os.environ.get(LOGS_ENV) or Path.cwd() / "logs")
    if root.exists() and not root.is_dir():
        raise RunDirError(f"{LOGS_ENV}={root}: is a file, not a folder for runs" if os.environ.get(LOGS_ENV)
                          else f"{root}: is a file, not a folder for runs")
    return root


def new_folder(name: str, root: Path | None = None) -> Path:
    """A fresh ``<root>/<name>-<YYYYmmdd-HHMMSS>[-k]`` folder (created; ``root``: the logs root)."""
    root = root or logs_root()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = root / f"{name}-{stamp}"
    k = 1
    while folder.exists():
        folder = root / f"{name}-{stamp}-{k}"
        k += 1
    try:
        folder.mkdir(parents=True)
    except OSError as e:
        raise RunDirError(f"cannot create the folder {folder}: {e.strerror or e}") from None
    return folder


def has_run(path: Path) -> bool:
    """Whether ``path`` holds a run's record (a config or a checkpoint)."""
    path = Path(path)
    return (path / "config.yaml").is_file() or any((path / CHECKPOINTS).glob("*.pt"))


def run_checkpoint(folder: Path) -> Path:
    """The checkpoint a folder stands for: a run's ``checkpoints/final.pt`` (else ``latest.pt``); a run's
    ``checkpoints`` folder stands for its run. A CheckpointError names what is missing."""
    folder = Path(folder)
    if folder.name == CHECKPOINTS and not (folder / CHECKPOINTS).is_dir():
        folder = folder.parent
    for name in CHECKPOINT_NAMES:
        if (folder / CHECKPOINTS / name).is_file():
            return folder / CHECKPOINTS / name
    raise CheckpointError(f"{folder}: no checkpoints/final.pt or checkpoints/latest.pt in this run")


def check_run_dir(path: Path | None, *, resume: bool = False, overwrite: bool = False) -> None:
    """A training's run folder: ``path`` (None: a new one under the logs root, which must be usable) may take the run.
    A folder that holds a run is refused unless ``resume`` (continue it: it needs ``checkpoints/latest.pt``) or
    ``overwrite`` (its outputs are replaced)."""
    if resume and overwrite:
        raise RunDirError("--resume and --overwrite exclude each other")
    if path is None:
        if resume:
            raise RunDirError("--resume needs the run folder to continue")
        logs_root()
        return
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path}: is a file, not a run folder")
    if resume:
        if not (path / CHECKPOINTS / "latest.pt").is_file():
            raise RunDirError(f"--resume {path}: no checkpoints/latest.pt to continue from")
    elif has_run(path) and not overwrite:
        raise RunDirError(f"{path} already holds a run: continue it with --resume, or replace it with --overwrite")


def check_out(out: Path, writes: Sequence[str] = (), overwrite: bool = False) -> None:
    """Refuse an output folder that is a file or a run's (or zoo entry's) own folder, or that already holds one of
    ``writes`` (names inside it) unless ``overwrite``. Nothing is written."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {out}: is a file, not a folder")
    if has_run(out) or (out / "card.json").is_file():
        raise RunDirError(f"--out {out}: is a run's own folder, whose record only its training writes; leave --out "
                          "out (a new folder under the logs root) or name another folder")
    clash = [w for w in writes if (out / w).exists()]
    if clash and not overwrite:
        raise RunDirError(f"--out {out} already holds {', '.join(clash)}: name another folder, or replace them with "
                          "--overwrite")


def prepare_out(out: Path, writes: Sequence[str] = (), overwrite: bool = False) -> Path:
    """``out`` checked (:func:`check_out`), created, and emptied of ``writes`` when ``overwrite`` (so no earlier
    figure is left beside the new results)."""
    out = Path(out)
    check_out(out, writes, overwrite)
    for w in writes:
        target = out / w
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        elif target.exists() or target.is_symlink():
            target.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create the output folder {out}: {e.strerror or e}") from None
    return out
