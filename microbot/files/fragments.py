"""Recipe fragments: a YAML file of recipe sections (``microbot sysid``'s ``sysid.yaml``, a lab's own settings) read
as the dotted ``key=value`` overrides it amounts to (light: only yaml and json, for the commands' checks)."""
from __future__ import annotations

import json
from pathlib import Path

import yaml

from microbot.errors import ConfigError


def fragment_overrides(path: str | Path) -> list[str]:
    """The dotted ``key=value`` overrides of a YAML fragment's nested keys (lists in flow style), in file order; a
    ConfigError names a missing file, bad YAML or a file that is not a mapping."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--with {path}: no such file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"--with {path}: not YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"--with {path}: expected a mapping of recipe sections (e.g. randomize:)")
    out: list[str] = []

    def walk(prefix: str, node) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}{k}.", v)
        else:
            out.append(f"{prefix[:-1]}={json.dumps(node) if isinstance(node, (list, bool)) or node is None else node}")

    walk("", data)
    return out
