"""The policy zoo: trained policies shipped with the package (the source tree's ``policies/``, installed as
``microbot._data.policies``), each with a card that says how it was made and how well it does.

An entry is a folder ``<zoo>/<name>/``:

- ``card.json``: the policy's provenance and its held-out evaluation (written by ``microbot policies add``, never by
  hand; see ``microbot.apps.zoo``). ``microbot policies evaluate`` runs the evaluation again after a change to the
  task: ``eval`` is the latest (with ``reevaluated``: when, by which commit and command), ``eval_history`` the
  earlier ones, oldest first (each with ``replaced`` and ``replaced_by_commit``). ``stages`` lists, in training
  order, each stage's name, weights file, resolved config, frames, wall time and training history; the last stage
  is the policy. Where a recipe was renamed after an entry was trained, ``training`` keeps the name it was trained
  under (``recipe``, as its ``argv`` and stages say) and adds, as text beside it, the recipe's name now
  (``recipe_now``), what the entry is (``recipe_note``) and the rename (``recipe_renamed``); ``microbot policies``
  lists the entry by the name now, the old one beside it.
- ``actor.pt``: the policy's actor weights, tensors only (read with ``torch.load(weights_only=True)``).
- ``stage<k>.pt``: the earlier stages of a chain (the curriculum figures evaluate each on its own task).

``zoo:NAME`` names an entry wherever a run or checkpoint is accepted (``load_checkpoint`` reads it as a checkpoint
holding ``actor``, ``config`` and ``state``); ``$MICROBOT_ZOO`` replaces the packaged zoo folder.
"""
from __future__ import annotations

import io
from pathlib import Path

import torch

from microbot import config
from microbot.errors import CheckpointError
from microbot.files import atomic
from microbot.files.jsonio import write_json
from microbot.files.zoo_cards import (
    CARD,
    FORMAT,
    MAX_BYTES,
    POLICY_FILE,
    PREFIX,
    ZOO_ENV,
    check_name,
    entry_dir,
    entry_of,
    is_entry,
    is_ref,
    names,
    read_card,
    root,
    sha256,
)

__all__ = ["CARD", "FORMAT", "MAX_BYTES", "POLICY_FILE", "PREFIX", "ZOO_ENV", "check_name", "entry_dir", "entry_of",
           "is_entry", "is_ref", "materialise", "names", "policy_file", "read_card", "read_checkpoint",
           "read_weights", "root", "sha256"]


def _stage_of(card: dict, file: str) -> tuple[int, dict]:
    for k, stage in enumerate(card["stages"]):
        if stage["file"] == file:
            return k, stage
    raise CheckpointError(f"{file}: not a weights file of zoo entry {card.get('name')!r}")


def read_weights(path: Path, stage: dict, map_location: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """An actor's weights (tensors only), checked against the card's checksum."""
    if sha256(path) != stage.get("sha256"):
        raise CheckpointError(f"{path}: its checksum differs from the card's (a changed or damaged file)")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # any unreadable file is one CheckpointError line
        raise CheckpointError(f"{path}: not readable as weights ({str(e).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: holds more than tensors")
    return state


def read_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict:
    """A zoo weights file as a checkpoint: ``actor``, ``config`` (the stage's), ``state`` (its history, frames,
    wall time) and ``zoo`` (the entry's name and stage index)."""
    path = Path(path)
    card = read_card(path.parent)
    k, stage = _stage_of(card, path.name)
    state = {"history": stage.get("history", []), "frames": stage.get("frames"), "wall_s": stage.get("wall_s")}
    return {"actor": read_weights(path, stage, map_location), "config": stage["config"], "state": state,
            "zoo": {"name": card["name"], "stage": k}}


def policy_file(folder: Path) -> Path:
    """The policy's weights file of an entry (its last stage)."""
    return Path(folder) / read_card(folder)["stages"][-1]["file"]


def materialise(folder: Path, dest: Path) -> Path:
    """An entry as run folders under ``dest``, for code that reads runs (``microbot reproduce``): a chain becomes
    ``dest/<k>-<stage>/`` per stage, a single run ``dest`` itself; each with ``checkpoints/final.pt`` (actor, config,
    state), ``config.yaml`` and ``summary.json``. Returns the policy's run folder."""
    card = read_card(folder)
    chain = len(card["stages"]) > 1
    last = dest
    for k, stage in enumerate(card["stages"]):
        run = dest / f"{k + 1}-{stage['name']}" if chain else dest
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        atomic.write_text(run / "config.yaml", config.to_yaml(stage["config"]))
        write_json(run / "summary.json", {"name": stage["name"], "zoo": card["name"], "frames": stage.get("frames"),
                                          "wall_s": stage.get("wall_s"), "history": stage.get("history", [])})
        buffer = io.BytesIO()  # as checkpoints.save_atomic (which imports this module): serialised, then written whole
        torch.save(read_checkpoint(Path(folder) / stage["file"]), buffer)
        atomic.write_bytes(run / "checkpoints" / "final.pt", buffer.getvalue())
        last = run
    return last
