"""Where the package's data lives: recipes, scenes, field tables, the Foxglove layout, the firmware sources and the
policy zoo.

An installed wheel carries the source tree's top-level ``recipes/``, ``assets/``, ``hw/`` and ``policies/`` folders as
the namespace packages ``microbot._data.<kind>``, found with :mod:`importlib`; a source checkout (an editable install,
or ``PYTHONPATH`` pointing at it) reads the folders in place. A user's own file is always a path.
"""
from __future__ import annotations

import importlib.util
from functools import cache
from pathlib import Path

from microbot.config import did_you_mean

KINDS = ("recipes", "assets", "hw", "policies")


@cache
def data_dir(kind: str) -> Path:
    """The folder of packaged data ``kind`` (``recipes``, ``assets`` or ``hw``)."""
    if kind not in KINDS:
        raise ValueError(f"data kind must be one of {', '.join(KINDS)}, got {kind!r}")
    try:
        spec = importlib.util.find_spec(f"microbot._data.{kind}")
    except ModuleNotFoundError:
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for location in spec.submodule_search_locations:
            if Path(location).is_dir():
                return Path(location)
    source = Path(__file__).resolve().parents[2] / kind  # a source checkout
    if source.is_dir():
        return source
    raise FileNotFoundError(f"microbot's {kind} data is missing: neither installed (microbot._data.{kind}) nor in a "
                            f"source checkout ({source}); reinstall microbot")


def data_path(kind: str, *parts: str) -> Path:
    """A path inside :func:`data_dir` (it need not exist)."""
    return data_dir(kind).joinpath(*parts)


def find_named(name_or_path: str | Path, directory: Path, what: str, suffixes: tuple[str, ...] = (".yaml", ".yml"),
               nested: tuple[str, ...] = ()) -> Path:
    """``name_or_path`` as a path if it names an existing file with one of ``suffixes``, else ``directory/<name>``
    plus the first suffix (a name may be ``<sub>/<stem>``); a FileNotFoundError suggests the closest names and lists
    them all, the files of ``directory`` and of its subfolders ``nested`` (as ``<sub>/<stem>``)."""
    p = Path(name_or_path)
    if p.suffix in suffixes and p.is_file():
        return p
    if p.suffix in suffixes and (len(p.parts) > 1 or p.is_absolute()):
        raise FileNotFoundError(f"{what} {str(name_or_path)!r}: no such file")
    candidate = directory / f"{name_or_path}{suffixes[0]}"
    if candidate.is_file():
        return candidate
    known = known_names(directory, suffixes, nested)
    raise FileNotFoundError(f"{what} {str(name_or_path)!r} not found{did_you_mean(str(name_or_path), known)} (a path "
                            f"to a {suffixes[0]} file, or one of: {', '.join(known) or 'none'})")


def known_names(directory: Path, suffixes: tuple[str, ...] = (".yaml", ".yml"), nested: tuple[str, ...] = ()
                ) -> list[str]:
    """The names :func:`find_named` lists for ``directory``: each file's stem, and ``<sub>/<stem>`` for the files of
    its subfolders ``nested``; sorted."""
    names = [q.stem for s in suffixes for q in directory.glob(f"*{s}")]
    names += [f"{sub}/{q.stem}" for sub in nested for s in suffixes for q in (directory / sub).glob(f"*{s}")]
    return sorted(names)
