"""Checkpoints: written atomically, read back as plain data only (``torch.load(weights_only=True)``: a crafted
file cannot run code), with the run's config stored as plain data and read back into a ``TrainConfig``.

A checkpoint is a dict: ``actor``, ``critic`` (state dicts), ``optim`` (optimiser state), ``state`` (frames,
batches, wall time, history, the logger's segment count), ``config`` (the resolved TrainConfig as plain data).
A policy of the zoo (``zoo:NAME``, an entry's folder or one of its weights files, ``microbot.runs.zoo``) reads as a
checkpoint with ``actor``, ``config`` and ``state`` only.
"""
from __future__ import annotations

import io
import pickle
import re
import zipfile
from pathlib import Path

import torch

from microbot import config
from microbot.errors import CheckpointError, ConfigError
from microbot.files import atomic
from microbot.files.folders import run_checkpoint
from microbot.recipes import TrainConfig
from microbot.runs import zoo

REQUIRED = ("actor", "config")
MCAP_MAGIC = b"\x89MCAP"
_GLOBAL = re.compile(r"unsupported GLOBAL ([\w.]+)")
# env keys of checkpoints written before the observation became a list of terms (and the floor came from the scene)
_OLD_OBS_KEYS = ("obs_extension", "obs_history", "obs_velocity_scale", "obs_target_error", "obs_error_scale")


def save_atomic(obj: dict, path: Path) -> None:
    """torch.save into memory, then ``microbot.files.atomic.write_bytes``: a crash or a full disk never leaves a
    half-written checkpoint, and the last complete one stays. ``path``'s folder is created, its parent is not (a run
    folder that vanished is a ``WriteError``, not a new folder on another disk)."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)  # serialised before the disk is touched: a failed write is a plain OSError, with errno
    try:
        path.parent.mkdir(exist_ok=True)
    except OSError as e:
        raise atomic.write_error(path, e) from None
    atomic.write_bytes(path, buffer.getvalue())


def checkpoint_file(path_or_run: str | Path) -> Path:
    """The ``.pt`` file: the path itself, a run folder's (or its ``checkpoints`` folder's) ``final.pt`` (else
    ``latest.pt``), or a zoo entry's policy (``zoo:NAME`` or the entry's folder)."""
    if zoo.is_ref(path_or_run):
        return zoo.policy_file(zoo.entry_dir(str(path_or_run)))
    p = Path(path_or_run)
    if p.is_dir() and zoo.is_entry(p):
        return zoo.policy_file(p)
    if p.is_dir():
        return run_checkpoint(p)  # a run folder, or its checkpoints folder
    if not p.is_file():
        raise CheckpointError(f"checkpoint not found: {p}")
    return p


def load_checkpoint(path_or_run: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """A checkpoint (a ``.pt`` file or a run folder) as plain data; a CheckpointError if it is missing, truncated,
    not a torch file, holds anything but data, or is not a microbot checkpoint."""
    p = checkpoint_file(path_or_run)
    if zoo.is_entry(p.parent):
        return zoo.read_checkpoint(p, map_location)
    if _head(p).startswith(MCAP_MAGIC):
        run = p.parent.parent if p.parent.name == "rollouts" else None
        raise CheckpointError(f"{p}: not a readable microbot checkpoint (an MCAP log, which `microbot replay` reads; "
                              f"evaluate {'its run ' + str(run) if run else 'a run folder'})")
    try:
        ck = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # garbage makes torch's unpickler raise almost anything (seen: AssertionError, EOFError)
        raise CheckpointError(f"{p}: not a readable microbot checkpoint ({_why(e)})") from None
    if not isinstance(ck, dict) or any(k not in ck for k in REQUIRED):
        raise CheckpointError(f"{p}: not a microbot checkpoint (needs {', '.join(REQUIRED)})")
    return ck


def _head(path: Path, n: int = 8) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except OSError:
        return b""


def _why(e: BaseException) -> str:
    """Why torch could not read a file, in our words: torch's own message advises loading with ``weights_only``
    off, which would run whatever code the file holds, so it is never passed on."""
    text = str(e)
    found = _GLOBAL.search(text)
    if found:
        return f"it holds {found.group(1)}, not only tensors and plain data; such files are refused, never unpickled"
    if isinstance(e, pickle.UnpicklingError):
        return "not a torch checkpoint file"
    if isinstance(e, EOFError) or "central directory" in text or isinstance(e, zipfile.BadZipFile):
        return "empty, truncated or damaged"
    if isinstance(e, OSError):
        return e.strerror or type(e).__name__
    line = text.strip().splitlines()[0] if text.strip() else type(e).__name__
    return "unreadable" if "weights_only" in line else line[:200]


def migrate_config(data: dict) -> dict:
    """A stored config in today's keys: older checkpoints' flat ``env.obs_*`` settings become ``env.obs`` terms
    (the same observation, in the same order) and ``env.floor_z`` (now read from the scene) is dropped."""
    env = dict(data.get("env", {}))
    if any(k in env for k in _OLD_OBS_KEYS):
        terms = ["mr_pos", "target_pos"]
        ext = env.pop("obs_extension", "none")
        if ext in ("velocity", "history"):
            terms.append(ext)
        if env.pop("obs_target_error", False):
            terms.append("target_error")
        obs = {"terms": terms}
        for old, new in (("obs_history", "history"), ("obs_velocity_scale", "velocity_scale"),
                         ("obs_error_scale", "error_scale")):
            if old in env:
                obs[new] = env.pop(old)
        env["obs"] = obs
    env.pop("floor_z", None)
    return {**data, "env": env}


def checkpoint_config(ck: dict, where: str = "checkpoint") -> TrainConfig:
    """The TrainConfig a checkpoint was trained with (keys added since then take their defaults)."""
    data = ck.get("config")
    if not isinstance(data, dict):
        raise CheckpointError(f"{where}: the checkpoint holds no config")
    try:
        return config.load(TrainConfig, migrate_config(data), where=where)
    except ConfigError as e:
        raise CheckpointError(f"{where}: its stored config is not valid here: {e}") from None
