"""Run folders: where runs go (``./logs`` of the working directory, or ``MICROBOT_LOGS``; ``microbot.files.folders``),
new
folders, the rule that a finished run is never silently overwritten, and where the apps that read a run write.

A run folder holds ``config.yaml`` (resolved), ``checkpoints/`` (``latest.pt``, ``final.pt``), ``tb/``
(TensorBoard), ``rollouts/`` (MCAP), ``summary.json`` and, after evaluation, ``eval.json`` and figures.
"""
from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

from microbot.errors import RunDirError
from microbot.files.folders import LOGS_ENV, check_run_dir, has_run, logs_root, new_folder, prepare_out
from microbot.runs import zoo

__all__ = ["LOGS_ENV", "RUN_OUTPUTS", "has_run", "logs_root", "new_run_dir", "output_dir", "prepare_run_dir",
           "source_label"]
# what a run writes; --overwrite removes exactly these, nothing else in the folder
RUN_OUTPUTS = ("config.yaml", "summary.json", "eval.json", "checkpoints", "tb", "rollouts",
               "distance_over_training.png", "heatmap_xy.png", "time_to_target.png")


def new_run_dir(name: str, root: Path | None = None) -> Path:
    """A fresh ``<root>/<name>-<YYYYmmdd-HHMMSS>[-k]`` folder (created; ``root``: the logs root)."""
    return new_folder(name, root)


def prepare_run_dir(path: Path | None, name: str, *, resume: bool = False, overwrite: bool = False) -> Path:
    """The folder a run writes to: ``path`` (created if missing), or a new one under :func:`logs_root`.

    A folder that already holds a run is refused unless ``resume`` (continue it) or ``overwrite`` (remove its
    outputs first); ``resume`` needs a folder with a checkpoint (``microbot.files.folders.check_run_dir``). Nothing is
    written before these checks pass.
    """
    check_run_dir(path, resume=resume, overwrite=overwrite)
    if path is None:
        return new_run_dir(name)
    path = Path(path)
    if resume:
        return path
    if has_run(path):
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


def source_label(source: str | Path) -> str:
    """A short name for the policy an app reads, for its output folder's name: a zoo entry's name, ``pid``, a run
    folder's name (for a checkpoint file: its run's, plus the file's stem unless it is ``final``)."""
    entry = zoo.entry_of(source)
    if entry is not None:
        return entry
    if str(source) == "pid":
        return "pid"
    p = Path(source).resolve()
    if p.is_file():
        run = p.parent.parent if p.parent.name == "checkpoints" else p.parent
        return run.name if p.stem == "final" else f"{run.name}-{p.stem}"
    return p.parent.name if p.name == "checkpoints" else p.name


def output_dir(what: str, label: str, out: Path | None = None, *, writes: Sequence[str] = (),
               overwrite: bool = False) -> Path:
    """The folder a command writes into (created): ``out`` if given (refused if it is a run's own folder, or if it
    holds one of ``writes`` unless ``overwrite``, which removes them first), else a new
    ``<what>-<label>-<time>`` folder under :func:`logs_root`."""
    if out is None:
        return new_folder(f"{what}-{label}")
    return prepare_out(Path(out), writes, overwrite)
