"""Config files: YAML mapped onto typed, validated dataclasses (OmegaConf structured configs).

This is the one loader of every kind of file the project reads as settings: training recipes and chains, navigation
and trajectory recipes, scene descriptions. A dataclass validates its own fields in ``__post_init__`` (a ValueError
whose message starts with the field's name); the loader runs those checks section by section, so an unknown key, a
wrong type or an out-of-range value is one :class:`~microbot.errors.ConfigError` line naming the dotted key and
where it came from: the file, or ``command line`` for a dotted ``key=value`` override. Overrides are checked
after the file, so a bad override never blames the file.
"""
from __future__ import annotations

import difflib
import operator
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, field, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import BooleanNode, DictConfig, FloatNode, IntegerNode, ListConfig, OmegaConf, StringNode
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from microbot.errors import ConfigError

T = TypeVar("T")
COMMAND_LINE = "command line"


def read_yaml(path: Path) -> DictConfig:
    """The mapping in the YAML file ``path`` (a ConfigError if it is not valid YAML or not a mapping)."""
    try:
        data = OmegaConf.load(path)
    except OmegaConfBaseException as e:
        raise ConfigError(f"{path}: {_first_line(e)}") from None
    except Exception as e:  # YAML syntax errors come as yaml's own exception types
        raise ConfigError(f"{path}: not valid YAML: {_first_line(e)}") from None
    if not isinstance(data, DictConfig):
        raise ConfigError(f"{path}: expected a mapping of settings, got a {type(data).__name__}")
    return data


def merge(schema: Any, data: Any, where: str) -> DictConfig:
    """``data`` (a mapping, DictConfig or dotted ``key=value`` list) merged onto ``schema`` with OmegaConf's type
    checks; an unknown key or a wrong type is a ConfigError naming the key and ``where``."""
    if isinstance(data, Sequence) and not isinstance(data, str):
        data = dotlist(data, where)
    base = OmegaConf.structured(schema) if not isinstance(schema, DictConfig) else schema
    try:
        return OmegaConf.merge(base, data)
    except ConfigKeyError as e:  # an unknown key: name the closest known ones
        raise ConfigError(f"{where}: unknown key '{_key(e)}'{did_you_mean(_key(e), key_kinds(base))}") from None
    except OmegaConfBaseException as e:
        raise ConfigError(f"{where}: key '{_key(e)}': {_first_line(e)}") from None


def dotlist(items: Sequence[str], where: str = COMMAND_LINE) -> DictConfig:
    """Dotted ``key=value`` strings as a DictConfig (values parsed as YAML)."""
    for item in items:
        if "=" not in str(item) or str(item).startswith("="):
            raise ConfigError(f"{where}: override {item!r} is not key=value")
    try:
        return OmegaConf.from_dotlist([str(i) for i in items])
    except OmegaConfBaseException as e:
        raise ConfigError(f"{where}: {_first_line(e)}") from None


def to_object(cfg: DictConfig, cls: type[T], where: str) -> T:
    """Instantiate ``cls`` from ``cfg``, running every nested dataclass's own checks (deepest first) so a failed
    check is reported with its dotted path."""
    _validate(cfg, cls, "", where)
    try:
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise ConfigError(f"{where}: key '{_key(e)}': {_first_line(e)}") from None


def load_layers(cls: type[T], layers: Sequence[tuple[Any, str]]) -> T:
    """``cls`` from layers of settings merged in order, each a (mapping, DictConfig or ``key=value`` list, where)
    pair; the result is validated after every layer, so an error names the layer that caused it."""
    cfg: Any = cls
    obj = None
    for data, where in layers:
        if isinstance(data, Sequence) and not isinstance(data, str) and not data:
            continue
        cfg = merge(cfg, data, where)
        obj = to_object(cfg, cls, where)
    if obj is None:
        obj = to_object(merge(cls, {}, "defaults"), cls, "defaults")
    return obj


def load(cls: type[T], source: str | Path | Mapping | DictConfig, overrides: Sequence[str] = (), *,
         where: str | None = None) -> T:
    """``cls`` from a YAML file (a path) or a mapping, then ``overrides`` (dotted ``key=value``, from the command
    line) on top: the file is validated on its own first (errors name the file), then with the overrides."""
    if isinstance(source, (str, Path)):
        where = where or str(source)
        source = read_yaml(Path(source))
    return load_layers(cls, [(source, where or "config"), (list(overrides), COMMAND_LINE)])


def to_yaml(obj: Any) -> str:
    """A config dataclass as YAML (loadable again with :func:`load`)."""
    return OmegaConf.to_yaml(OmegaConf.structured(obj))


def to_container(obj: Any) -> dict:
    """A config dataclass as plain data (dicts, lists, numbers, strings): safe to store in a checkpoint."""
    return OmegaConf.to_container(OmegaConf.structured(obj), resolve=True)


def changes(old: Any, new: Any) -> list[str]:
    """The dotted keys whose values differ between two config dataclasses (a key only one of them has counts)."""
    a, b = _flat(to_container(old)), _flat(to_container(new))
    return sorted(k for k in a.keys() | b.keys() if a.get(k, MISSING) != b.get(k, MISSING))


def _flat(data: Mapping, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, Mapping) and v else {f"{prefix}{k}": v})
    return out


_KINDS = ((BooleanNode, "bool"), (IntegerNode, "int"), (FloatNode, "float"), (StringNode, "str"), (ListConfig, "list"),
          (DictConfig, "dict"))


def key_kinds(cls_or_cfg: Any) -> dict[str, str]:
    """Every dotted key of a config class (or structured DictConfig) -> its kind: ``int``, ``float``, ``bool``,
    ``str``, ``list``, ``dict`` (a mapping whose keys are free) or ``any``; ``?`` appended when it may be null."""
    node = cls_or_cfg if isinstance(cls_or_cfg, DictConfig) else OmegaConf.structured(cls_or_cfg)
    out: dict[str, str] = {}
    for key in node.keys():  # noqa: SIM118 - a DictConfig iterates its keys only through keys()
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_none() and OmegaConf.get_type(child) not in (dict, None):
            out.update({f"{key}.{k}": v for k, v in key_kinds(child).items()})
            continue
        kind = next((name for cls, name in _KINDS if isinstance(child, cls)), "any")
        out[str(key)] = kind + ("?" if child._is_optional() else "")
    return out


# a field's range, declared once with ``bounded``: checked by the class (``check_bounds`` in its __post_init__) and,
# through ``microbot/config_keys.json``, by the command line before the heavy imports (``microbot.preflight``)
BOUNDS = "bounds"
_OPS = {"ge": (">=", operator.ge), "gt": (">", operator.gt), "le": ("<=", operator.le), "lt": ("<", operator.lt)}


def bounded(default: Any, *, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None) -> Any:
    """A dataclass field with ``default`` whose value must be >= ``ge``, > ``gt``, <= ``le`` and < ``lt`` (those
    given; in the field's own unit). A field that may be None is checked only when it is a number. Every range a
    config class enforces on one value is declared so: the command line then checks it before the heavy imports."""
    limits = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt)) if v is not None}
    return field(default=default, metadata={BOUNDS: limits})


def out_of_bounds(name: str, value: Any, limits: Mapping[str, float]) -> str | None:
    """``"n must be >= 1, got -5"`` if ``value`` breaks ``limits`` (as ``bounded`` takes them), else None."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if number and all(op(value, limits[k]) for k, (_, op) in _OPS.items() if k in limits):
        return None
    wanted = " and ".join(f"{sym} {limits[k]:g}" for k, (sym, _) in _OPS.items() if k in limits)
    return f"{name} must be {wanted}, got {value!r}"


def check_bounds(obj: Any) -> None:
    """``ValueError`` naming the first field of the dataclass ``obj`` outside its declared range (``bounded``)."""
    for f in fields(obj):
        limits = f.metadata.get(BOUNDS)
        value = getattr(obj, f.name)
        if limits and value is not None and (problem := out_of_bounds(f.name, value, limits)):
            raise ValueError(problem)


def key_bounds(cls: type) -> dict[str, dict[str, float]]:
    """Every dotted key of a config class with a declared range -> its limits (nested sections included)."""
    out: dict[str, dict[str, float]] = {}
    for f in fields(cls):
        if f.metadata.get(BOUNDS):
            out[f.name] = dict(f.metadata[BOUNDS])
        sub = f.default_factory() if f.default_factory is not MISSING else f.default
        if is_dataclass(sub):
            out.update({f"{f.name}.{k}": v for k, v in key_bounds(type(sub)).items()})
    return out


def did_you_mean(key: str, known: Iterable[str]) -> str:
    """``"; did you mean 'a' or 'b'?"`` naming up to three of the ``known`` dotted keys (or their sections) closest to
    ``key``: in its own section, a similar name (the most similar first), its initials or a prefix; elsewhere, the
    same or a very similar name. ``""`` if none is close. Also for names without sections (recipes, entries)."""
    names = set(known)
    names |= {k.rsplit(".", i)[0] for k in list(names) for i in range(1, k.count(".") + 1)}  # the sections too
    section, _, leaf = key.rpartition(".")
    split = [(k, *k.rpartition(".")[::2]) for k in sorted(names)]
    alike = [(k, name) for k, s, name in split if s == section and _alike(leaf, name)]
    picks = [k for k, name in sorted(alike, key=lambda a: -difflib.SequenceMatcher(None, leaf, a[1]).ratio())]
    picks += [k for k, s, name in split if s != section and name == leaf]
    if not picks:
        picks = [k for k, s, name in split if difflib.SequenceMatcher(None, leaf, name).ratio() >= 0.8]
    picks = picks[:3]
    return "; did you mean " + " or ".join(f"'{k}'" for k in picks) + "?" if picks else ""


def _alike(a: str, b: str) -> bool:
    """Whether the name ``a`` someone wrote may mean the setting ``b``: close spellings, one the initials of the
    other's words (``lr``, ``learning_rate``), ``b`` a start of ``a`` (``n``, ``num``) or ``a`` of ``b`` (from two
    letters)."""
    def initials(s: str) -> str:
        return "".join(w[0] for w in s.split("_") if w) if "_" in s else ""

    return (difflib.SequenceMatcher(None, a, b).ratio() >= 0.75 or a == initials(b) or b == initials(a)
            or a.startswith(b) or (len(a) >= 2 and b.startswith(a)))


def _validate(node: DictConfig, cls: type, path: str, where: str) -> None:
    """Instantiate every dataclass section below ``node`` (deepest first), naming the failing section."""
    if not is_dataclass(cls):
        return
    for f in fields(cls):
        child = node.get(f.name) if f.name in node else None
        if isinstance(child, DictConfig) and is_dataclass(OmegaConf.get_type(child)):
            _validate(child, OmegaConf.get_type(child), f"{path}{f.name}.", where)
    try:
        OmegaConf.to_object(node)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{where}: {path}{e}") from None
    except OmegaConfBaseException as e:
        raise ConfigError(f"{where}: key '{path}{_key(e)}': {_first_line(e)}") from None


def _key(e: OmegaConfBaseException) -> str:
    return str(getattr(e, "full_key", None) or "?")


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
