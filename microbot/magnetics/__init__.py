"""Field models of electromagnetic actuation systems, and the wrench / allocation helpers on top of them."""
from __future__ import annotations

from pathlib import Path

from microbot.files.field_files import DEFAULT_MAX_CURRENT, NAMED_MODELS, field_model_path, fields_dir, max_current
from microbot.files.field_files import read_field_file as _read
from microbot.magnetics.base import FieldModel
from microbot.magnetics.coils import CoilSystem
from microbot.magnetics.constant import ConstantActuation
from microbot.magnetics.grid import FieldGrid
from microbot.magnetics.mpem import MPEM
from microbot.magnetics.wrench import actuation_matrix, allocate, dipole_wrench, field_at, gradient_at


def load_field_model(name_or_path: str | Path = "paper") -> FieldModel:
    """Load a field model by name (``paper``, ``paper_centre``, ``octomag``) or from a YAML file.

    The file format is recognised from its content: an MPEM calibration (``Coil_List``), a constant table
    (``field``/``grad_x``...), or a coil geometry (``coils``).
    """
    path = field_model_path(name_or_path)
    data = _read(path)
    if isinstance(data, dict) and "Coil_List" in data:
        return MPEM.from_yaml(path)
    if isinstance(data, dict) and "field" in data:
        return ConstantActuation.from_yaml(path)
    if isinstance(data, dict) and "coils" in data:
        return CoilSystem.from_yaml(path)
    raise ValueError(f"{path}: not a known field-model file (expected MPEM 'Coil_List', a 'field' table or 'coils')")


__all__ = [
    "FieldModel", "CoilSystem", "ConstantActuation", "FieldGrid", "MPEM", "load_field_model", "max_current",
    "field_model_path", "fields_dir", "DEFAULT_MAX_CURRENT", "NAMED_MODELS", "dipole_wrench", "actuation_matrix",
    "allocate", "field_at", "gradient_at",
]
