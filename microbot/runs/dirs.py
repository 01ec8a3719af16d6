"""Run folders: where runs go (``./logs`` of the working directory, or ``MICROBOT_LOGS``), new folders, and the
rule that a finished run is never silently overwritten.

A run folder holds ``config.yaml`` (resolved), ``checkpoints/`` (``latest.pt``, ``final.pt``), ``tb/``
(TensorBoard), ``rollouts/`` (MCAP), ``summary.json`` and, after evaluation, ``eval.json`` and figures.
"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from microbot.errors import RunDirError
from microbot.runs import zoo

LOGS_ENV = "MICROBOT_LOGS"
# what a run writes; --overwrite removes exactly these, nothing else in the folder
RUN_OUTPUTS = ("config.yaml", "summary.json", "eval.json", "checkpoints", "tb", "rollouts",
               "distance_over_training.png", "heatmap_xy.png", "time_to_target.png")


def logs_root() -> Path:
    """``$MICROBOT_LOGS`` if set, else ``./logs`` of the working directory (a RunDirError if it is a file)."""
    root = Path(os.environ.get(LOGS_ENV) or Path.cwd() / "logs")
    if root.exists() and not root.is_dir():
        raise RunDirError(f"{LOGS_ENV}={root}: is a file, not a folder for runs" if os.environ.get(LOGS_ENV)
                          else f"{root}: is a file, not a folder for runs")
    return root


def new_run_dir(name: str, root: Path | None = None) -> Path:
    """A fresh ``<root>/<name>-<YYYYmmdd-HHMMSS>[-k]`` folder (created)."""
    root = root or logs_root()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run = root / f"{name}-{stamp}"
    k = 1
    while run.exists():
        run = root / f"{name}-{stamp}-{k}"
        k += 1
    try:
        run.mkdir(parents=True)
    except OSError as e:
        raise RunDirError(f"cannot create the run folder {run}: {e.strerror or e}") from None
    return run


def has_run(path: Path) -> bool:
    """Whether ``path`` already holds a run's outputs (a config or a checkpoint)."""
    return (path / "config.yaml").is_file() or any((path / "checkpoints").glob("*.pt"))


def prepare_run_dir(path: Path | None, name: str, *, resume: bool = False, overwrite: bool = False) -> Path:
    """The folder a run writes to: ``path`` (created if missing), or a new one under :func:`logs_root`.

    A folder that already holds a run is refused unless ``resume`` (continue it) or ``overwrite`` (remove its
    outputs first); ``resume`` needs a folder with a checkpoint. Nothing is written before these checks pass.
    """
    if resume and overwrite:
        raise RunDirError("--resume and --overwrite exclude each other")
    if path is None:
        if resume:
            raise RunDirError("--resume needs the run folder to continue")
        return new_run_dir(name)
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path}: is a file, not a run folder")
    if resume:
        if not (path / "checkpoints" / "latest.pt").is_file():
            raise RunDirError(f"--resume {path}: no checkpoints/latest.pt to continue from")
        return path
    if has_run(path):
        if not overwrite:
            raise RunDirError(f"{path} already holds a run: continue it with --resume, or replace it with --overwrite")
        for item in RUN_OUTPUTS:
            target = path / item
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create the run folder {path}: {e.strerror or e}") from None
    return path


def output_dir(source: str | Path, out: Path | None, what: str) -> Path:
    """Where an app that reads a run writes (created): ``out``; for a zoo policy, a new ``<what>-<name>-<time>``
    folder under :func:`logs_root` (never into the zoo); else the run folder, or a checkpoint's run folder."""
    if out is None and zoo.entry_of(source) is not None:
        return new_run_dir(f"{what}-{zoo.entry_of(source)}")
    if out is None:
        src = Path(source)
        out = src if src.is_dir() else src.resolve().parent.parent
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create the output folder {out}: {e.strerror or e}") from None
    return out
