"""The policy zoo's entries and cards, read without torch (``microbot policies`` lists the zoo in well under a second;
``microbot.runs.zoo`` adds the weights). See ``microbot.runs.zoo`` for what an entry holds.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

from microbot.errors import CheckpointError
from microbot.files.resources import data_dir

PREFIX = "zoo:"
CARD = "card.json"
POLICY_FILE = "actor.pt"
ZOO_ENV = "MICROBOT_ZOO"
FORMAT = 1
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
MAX_BYTES = 1_000_000  # one weights file: the repository keeps policies only up to this size
EVAL_N_MIN = 2  # held-out episodes: a spread needs two


def root() -> Path:
    """The zoo folder: ``$MICROBOT_ZOO`` if set, else the packaged ``policies/``."""
    return Path(os.environ[ZOO_ENV]) if os.environ.get(ZOO_ENV) else data_dir("policies")


def check_name(name: str) -> str:
    """``name`` if it is a valid entry name (letters, digits, ``_ . -``; at most 64), else a CheckpointError."""
    if not NAME_RE.match(name):
        raise CheckpointError(f"zoo entry name {name!r}: use letters, digits, '_', '.' and '-' (at most 64, "
                              "starting with a letter or digit)")
    return name


def check_eval_n(n: int | None) -> int | None:
    """``n`` (held-out episodes asked for; None: the default) if it is at least ``EVAL_N_MIN``, else a
    CheckpointError."""
    if n is not None and n < EVAL_N_MIN:
        raise CheckpointError(f"--eval-n must be >= {EVAL_N_MIN} (a spread needs two episodes), got {n}")
    return n


def is_ref(source: str | Path) -> bool:
    """Whether ``source`` is a ``zoo:NAME`` reference."""
    return isinstance(source, str) and source.startswith(PREFIX)


def names(zoo: Path | None = None) -> list[str]:
    """The entries of the zoo (folders with a card), sorted."""
    zoo = zoo or root()
    return sorted(p.name for p in zoo.iterdir() if (p / CARD).is_file()) if zoo.is_dir() else []


def entry_dir(ref: str, zoo: Path | None = None) -> Path:
    """The folder of ``zoo:NAME`` (or a bare NAME); a CheckpointError naming the known entries if there is none."""
    name = ref[len(PREFIX):] if is_ref(ref) else ref
    zoo = zoo or root()
    folder = zoo / check_name(name)
    if not (folder / CARD).is_file():
        known = ", ".join(names(zoo)) or "none"
        raise CheckpointError(f"no policy {name!r} in the zoo ({zoo}); entries: {known}")
    return folder


def is_entry(folder: Path) -> bool:
    return (Path(folder) / CARD).is_file()


def entry_of(source: str | Path) -> str | None:
    """The entry's name if ``source`` is a zoo policy (``zoo:NAME``, an entry's folder or weights file), else None."""
    if is_ref(source):
        return str(source)[len(PREFIX):]
    p = Path(source)
    folder = p if p.is_dir() else p.parent
    return folder.name if is_entry(folder) else None


def read_card(folder: Path) -> dict:
    """An entry's card; a CheckpointError if it is missing, not JSON, or not a zoo card of this format."""
    path = Path(folder) / CARD
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: not a readable zoo card ({e})") from None
    if not isinstance(card, dict) or card.get("format") != FORMAT or not card.get("stages"):
        raise CheckpointError(f"{path}: not a zoo card of format {FORMAT} with its stages")
    return card


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
