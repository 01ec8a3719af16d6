"""Where a run came from: the recipe and overrides, the command line, the machine and GPU, package versions and the
commit — recorded in ``summary.json`` by training and copied into a policy's zoo card.

The commit is ``$MICROBOT_COMMIT`` where it is set (a GPU machine gets a copy of the tree, whose ``.git``, if any, may
be another commit's: session 13's copies carried one at 1f65c6a), else ``git rev-parse HEAD`` of the source checkout
microbot runs from (with ``dirty`` when tracked files differ from it), else None.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import torch

COMMIT_ENV = "MICROBOT_COMMIT"
PACKAGES = ("microbot", "torch", "torchrl", "tensordict", "mujoco", "mujoco-warp", "warp-lang", "numpy", "magpylib")


def versions() -> dict[str, str | None]:
    """The installed version of each package in ``PACKAGES`` (None: not installed) and Python's."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(device: torch.device | str | None = None) -> dict:
    """The host: OS, CPU model and core count, and the GPU ``device`` runs on (None on the CPU)."""
    dev = torch.device(device) if device is not None else None
    gpu = torch.cuda.get_device_name(dev) if dev is not None and dev.type == "cuda" else None
    return {"os": f"{platform.system()} {platform.release()}", "cpu": _cpu_model(), "cpu_count": os.cpu_count(),
            "gpu": gpu, "cuda": torch.version.cuda if gpu else None}


def commit() -> dict:
    """``{"sha": ..., "dirty": ...}``: ``$MICROBOT_COMMIT`` (dirty unknown) where set, else the checkout's."""
    if sha := os.environ.get(COMMIT_ENV):
        return {"sha": sha, "dirty": None}
    root = Path(__file__).resolve().parents[2]
    if (root / ".git").exists():
        try:
            sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                 timeout=10, check=True).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10, check=True).stdout.strip()
            return {"sha": sha, "dirty": bool(dirty)}
        except (OSError, subprocess.SubprocessError):
            pass
    return {"sha": None, "dirty": None}


def collect(recipe: str, overrides: list[str] | None, device: torch.device | str | None = None) -> dict:
    """The provenance of a run started now from ``recipe`` with ``overrides`` (None: not known, e.g. a run started
    from Python with a config object)."""
    return {"recipe": str(recipe), "overrides": None if overrides is None else list(overrides), "argv": list(sys.argv),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "machine": machine(device), "versions": versions(),
            "commit": commit()}
