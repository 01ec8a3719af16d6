"""Finding named YAML files (recipes, scenes, trajectories) in the project's folders."""
from __future__ import annotations

from pathlib import Path


def find_yaml(name_or_path: str | Path, directory: Path, what: str) -> Path:
    """A .yaml path as given, or ``directory/<name>.yaml``; FileNotFoundError listing the known names."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    candidate = directory / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    known = ", ".join(sorted(q.stem for q in directory.glob("*.yaml")))
    raise FileNotFoundError(f"{what} {str(name_or_path)!r} not found (a path to a .yaml, or one of: {known})")


def load_dataclass_yaml(path: Path, cls: type, data: object = None):
    """``cls(**mapping)`` from the YAML file ``path`` (or its already-parsed ``data``); an unknown key, a
    missing required one or a value ``cls`` rejects is a ValueError naming the file."""
    from dataclasses import fields

    import yaml

    data = yaml.safe_load(path.read_text()) if data is None else data
    known = {f.name for f in fields(cls)}
    if not isinstance(data, dict) or set(data) - known:
        raise ValueError(f"{path}: unknown key(s) {sorted(set(data) - known) if isinstance(data, dict) else data!r}; "
                         f"known: {sorted(known)}")
    try:
        return cls(**data)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None
