"""The field models' files and their coil current ratings, read with nothing heavier than PyYAML (so the command line
checks ``env.i_max`` before it imports torch; ``microbot.magnetics`` loads the models themselves). Currents A."""
from __future__ import annotations

from functools import cache
from pathlib import Path

import yaml

from microbot.files.resources import data_dir

DEFAULT_MAX_CURRENT = 8.0  # A: the project's coil driver (hw/, Pololu G2 24v21) and the paper's EAS
NAMED_MODELS = {
    "paper": "paper_coils.yaml",  # default: physical coil model of the paper's EAS
    "paper_centre": "paper_centre.yaml",  # the authors' constant tables
    "octomag": "octomag_mpem.yaml",  # ETH OctoMag MPEM calibration
}


def fields_dir() -> Path:
    return data_dir("assets") / "fields"


def field_model_path(name_or_path: str | Path) -> Path:
    """The YAML file of a named model (``paper``, ``paper_centre``, ``octomag``) or a path to one."""
    path = fields_dir() / NAMED_MODELS[name_or_path] if name_or_path in NAMED_MODELS else Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"field model {str(name_or_path)!r}: no such file {path} (named models: {', '.join(NAMED_MODELS)})"
        )
    return path


@cache
def read_field_file(path: Path) -> object:
    """A field model file's YAML content (read once)."""
    return yaml.safe_load(path.read_text())


def max_current(name_or_path: str | Path = "paper") -> float:
    """The coil current rating (A) of a field model: its file's ``max_current_A``, else the project's coil driver
    rating (8 A). A recipe's ``i_max`` above it is refused."""
    data = read_field_file(field_model_path(name_or_path))
    value = data.get("max_current_A", DEFAULT_MAX_CURRENT) if isinstance(data, dict) else DEFAULT_MAX_CURRENT
    return float(value)


def check_i_max(i_max: float, field_model: str | Path) -> None:
    """``ValueError`` (naming ``i_max`` or ``field_model``) unless 0 < ``i_max`` (A) <= the field model's rating."""
    try:
        rated = max_current(field_model)
    except FileNotFoundError as e:
        raise ValueError(f"field_model: {e}") from None
    if not 0 < i_max <= rated:
        raise ValueError(f"i_max must be in (0, {rated:g}] A (the rating of field model {str(field_model)!r}'s "
                         f"coil drivers), got {i_max}")
