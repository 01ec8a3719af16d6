"""The checks a command runs on its input before it imports torch and the simulator (about 0.3 s instead of ~10 s):
recipes and trajectories that resolve, override keys that exist (with the closest keys when one does not), values
of the right kind and within their declared range (``config.bounded``), ``env.i_max`` within its field model's
rating, a device that is there, MCAP files that are MCAP, a run, checkpoint or zoo policy that is there, and a
sysid fit that rests on enough to compensate with (``check_compensation``). Each
failure is the same one-line :class:`~microbot.errors.UserError` the full loaders would raise later; what only the
config classes can judge (checks that span several keys) is still checked by them.

The keys and the declared ranges come from ``microbot/config_keys.json``, the config tree's copy that
``microbot.recipes.keys`` writes from the classes (a test keeps the two equal).
"""
from __future__ import annotations

import ctypes
import json
import math
import os
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from microbot import config
from microbot.errors import CheckpointError, ConfigError, UserError
from microbot.files import field_files, folders
from microbot.files.resources import data_dir, find_named

KEYS_FILE = Path(__file__).with_name("config_keys.json")
# where each kind of recipe lives in the packaged recipes, what it is called in an error, and its subfolders (a
# recipe there is named <sub>/<stem>, e.g. rig/rig_chain)
FOLDERS = {"train": ("", "recipe", ("rig",)), "navigation": ("navigation", "navigation recipe", ()),
           "trajectory": ("trajectories", "trajectory recipe", ())}
_CHECKS = {"int": lambda v: isinstance(v, int) and not isinstance(v, bool), "bool": lambda v: isinstance(v, bool),
           "float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
           "str": lambda v: isinstance(v, (str, int, float, bool)), "list": lambda v: isinstance(v, (list, ListConfig)),
           "dict": lambda v: isinstance(v, (dict, DictConfig)), "any": lambda v: True}
_NAMES = {"int": "a whole number", "float": "a number", "bool": "true or false", "str": "a text",
          "list": "a list like [a,b]", "dict": "a mapping"}


@cache
def _stored() -> dict:
    return json.loads(KEYS_FILE.read_text())


def keys(kind: str) -> dict[str, str]:
    """Dotted key -> kind of value for a kind of recipe (``train``, ``chain``, ``navigation``,
    ``navigation_dynamic``, ``trajectory``)."""
    return _stored()["kinds"][kind]


def bounds(kind: str) -> dict[str, dict[str, float]]:
    """Dotted key -> declared range (``config.bounded``: ``ge``, ``gt``, ``le``) for a kind of recipe."""
    return _stored()["bounds"][kind]


def recipe_file(kind: str, name_or_path: str | Path) -> Path:
    """The YAML file of a recipe of ``kind`` (``train``, ``navigation``, ``trajectory``): a path, or a packaged name."""
    sub, what, nested = FOLDERS[kind]
    try:
        return find_named(name_or_path, data_dir("recipes") / sub if sub else data_dir("recipes"), what, nested=nested)
    except FileNotFoundError as e:
        raise ConfigError(str(e)) from None


def check_overrides(kind: str, overrides: Sequence[str], where: str = config.COMMAND_LINE) -> dict[str, Any]:
    """Every ``key=value`` names a key of ``kind``'s config tree and gives a value of its kind (and range); returns
    them flat (dotted key -> value)."""
    if not overrides:
        return {}
    flat = _flatten(OmegaConf.to_container(config.dotlist(list(overrides), where)), kind)
    _check(flat, kind, where)
    return flat


def check_train_recipe(name_or_path: str | Path, overrides: Sequence[str] = ()) -> bool:
    """A training recipe or chain: the file resolves, its keys (and each stage's) exist, and so do the overrides';
    values of the right kind and range, ``env.i_max`` within its field model's rating, ``env.device`` a device.
    Returns whether it is a chain."""
    path = recipe_file("train", name_or_path)
    data = _mapping(path)
    if "chain" not in data:
        flat = _flatten(data, "train")
        _check(flat, "train", str(path))
        check_env([(flat, str(path)), (check_overrides("train", overrides), config.COMMAND_LINE)])
        return False
    _check(_flatten(data, "chain"), "chain", str(path))
    every = check_overrides("train", [*(data.get("overrides") or []), *overrides])
    for stage in data.get("chain") or []:
        stage_path = recipe_file("train", str(stage))
        where = f"{stage_path} (chain stage {stage!r})"
        flat = _flatten(_mapping(stage_path), "train")
        _check(flat, "train", where)
        check_env([(flat, where), (every, config.COMMAND_LINE)])
    return True


def check_run_overrides(source: str | Path, overrides: Sequence[str]) -> None:
    """Overrides of a run's config (``eval RUN key=value``), checked as ``check_env`` does on top of the run's own
    ``config.yaml`` where the source is a run folder (its field model; a checkpoint or zoo entry: the defaults)."""
    flat = check_overrides("train", overrides)
    run = Path(source)
    run = run.parent if run.name == folders.CHECKPOINTS else run
    layers = [(flat, config.COMMAND_LINE)]
    known = (run / "config.yaml").is_file()
    if known:
        layers.insert(0, (_flatten(_mapping(run / "config.yaml"), "train"), str(run / "config.yaml")))
    check_env(layers, "paper" if known else None)


def check_env(layers: Sequence[tuple[Mapping[str, Any], str]], field_model: str | None = "paper") -> None:
    """The env values that need more than their key's range, over layers of flat settings (the later wins; each
    with where it came from): ``env.i_max`` (A) within the rating of ``env.field_model`` (where a layer names
    ``env.i_max``, and the field model is known: named by a layer, else ``field_model``, the default), and
    ``env.device`` a device."""
    merged: dict[str, tuple[Any, str]] = {}
    for flat, where in layers:
        merged |= {k: (v, where) for k, v in flat.items() if k in ("env.i_max", "env.field_model", "env.device")}
    if field_model is not None:
        merged.setdefault("env.field_model", (field_model, ""))
    if "env.i_max" in merged and "env.field_model" in merged:
        (i_max, where), (model, model_where) = merged["env.i_max"], merged["env.field_model"]
        try:
            field_files.check_i_max(float(i_max), model)
        except ValueError as e:
            raise ConfigError(f"{model_where if str(e).startswith('field_model') else where}: env.{e}") from None
    if "env.device" in merged:
        check_device(merged["env.device"][0])


def check_kind_recipe(kind: str, name_or_path: str | Path, overrides: Sequence[str] = ()) -> None:
    """A navigation or trajectory recipe: the file resolves, its keys and the overrides' exist (a navigation
    recipe with ``kind: dynamic`` has the moving-obstacle keys)."""
    path = recipe_file(kind, name_or_path)
    data = _mapping(path)
    if kind == "navigation" and data.get("kind") == "dynamic":
        kind = "navigation_dynamic"
    _check(_flatten(data, kind), kind, str(path))
    check_overrides(kind, overrides)


def check_source(source: str | Path) -> None:
    """A policy source is there: ``pid``, ``zoo:NAME`` with a card, a run folder (or its ``checkpoints`` folder) with
    a checkpoint, or a file. Reading it (a CheckpointError if it is not a checkpoint) is left to the loader."""
    text = str(source)
    if text == "pid":
        return
    if text.startswith("zoo:"):
        zoo = Path(os.environ["MICROBOT_ZOO"]) if os.environ.get("MICROBOT_ZOO") else data_dir("policies")
        if not (zoo / text[4:] / "card.json").is_file():
            known = sorted(p.parent.name for p in zoo.glob("*/card.json")) if zoo.is_dir() else []
            raise CheckpointError(f"no policy {text[4:]!r} in the zoo ({zoo}); entries: {', '.join(known) or 'none'}")
        return
    p = Path(source)
    if p.is_dir():
        if not (p / "card.json").is_file():
            folders.run_checkpoint(p)
        return
    if not p.is_file():
        raise CheckpointError(f"checkpoint not found: {p}")


def _mapping(path: Path) -> dict:
    data = OmegaConf.to_container(config.read_yaml(path))
    return data if isinstance(data, dict) else {}


def _flatten(data: Mapping, kind: str, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> value; a mapping is entered where the tree has keys below it (not under a free ``dict``)."""
    tree = keys(kind)
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and tree.get(key, "").rstrip("?") != "dict" and _is_section(key, tree):
            out.update(_flatten(v, kind, key + "."))
        else:
            out[key] = v
    return out


def _is_section(key: str, tree: Mapping[str, str]) -> bool:
    return any(k.startswith(key + ".") for k in tree) or key not in tree


def _check(flat: Mapping[str, Any], kind: str, where: str) -> None:
    """Each key is in the tree (or below a free ``dict``) and its value of the key's kind (null where allowed)."""
    tree = keys(kind)
    for key, value in flat.items():
        bare = key.split("[", 1)[0]
        if bare not in tree:
            if any(bare.startswith(k + ".") and tree[k].rstrip("?") in ("dict", "any") for k in tree):
                continue
            raise ConfigError(f"{where}: unknown key '{bare}'{config.did_you_mean(bare, tree)}")
        want = tree[bare]
        if bare != key or (value is None and want.endswith("?")) or (isinstance(value, str) and "${" in value):
            continue  # an element of a list, an allowed null, an interpolation: judged by the loader
        if value is None or not _CHECKS[want.rstrip("?")](value):
            raise ConfigError(f"{where}: key '{bare}': {value!r} is not {_NAMES.get(want.rstrip('?'), want)}")
        limits = bounds(kind).get(bare)
        if limits and (problem := config.out_of_bounds(bare, value, limits)):
            raise ConfigError(f"{where}: {problem}")


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the 8 bytes every MCAP file starts with (and a complete one ends with)


def is_mcap(path: str | Path) -> bool:
    """Whether ``path`` is a file that starts with the MCAP magic (its first 8 bytes are read)."""
    p = Path(path)
    if not p.is_file():
        return False
    with open(p, "rb") as f:
        return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC


def check_mcaps(paths: Sequence[str | Path]) -> None:
    """Every path is an MCAP file (a UserError naming the first that is missing or is something else)."""
    for p in map(Path, paths):
        if not p.is_file():
            raise UserError(f"no MCAP file at {p}")
        if not is_mcap(p):
            raise UserError(f"{p}: not an MCAP file")


def check_rollout_inputs(paths: Sequence[str | Path]) -> None:
    """Logged runs to read (``sysid``): run folders with ``rollouts/*.mcap`` (or ``*.mcap``), MCAP files or saved
    ``.pt`` rollouts (read as data later); a UserError names the first that is none of them."""
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted((p / "rollouts").glob("*.mcap")) or sorted(p.glob("*.mcap"))
            if not found:
                raise UserError(f"{p}: no rollouts/*.mcap in this run directory")
            check_mcaps(found)
        elif p.suffix == ".mcap":
            check_mcaps([p])
        elif not (p.suffix == ".pt" and p.is_file()):
            raise UserError(f"{p}: no such file or folder" if not p.exists()
                            else f"{p}: not a run directory, .mcap or .pt rollout")


def check_device(name: str | None) -> None:
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N``; a CUDA device only where the NVIDIA driver is installed (whether
    that device is there is checked when it is used)."""
    if not (name is None or name in ("auto", "cpu", "cuda") or (name.startswith("cuda:") and name[5:].isdigit())):
        raise UserError(f"device {name!r}: not a device (use auto, cpu, cuda or cuda:N)")
    if name is not None and name.startswith("cuda") and not has_cuda_driver():
        raise UserError(f"device {name!r}: no CUDA device on this machine (no NVIDIA driver; use cpu or auto)")


@cache
def has_cuda_driver() -> bool:
    """Whether the NVIDIA driver's library loads (what torch needs for any CUDA device); nothing is initialised."""
    try:
        ctypes.CDLL("libcuda.so.1")
    except OSError:
        return False
    return True


def check_positive(**values: float | None) -> None:
    """Each named number is > 0 (None: not given)."""
    for name, v in values.items():
        if v is not None and not v > 0:
            raise UserError(f"--{name.replace('_', '-')} must be > 0, got {v:g}")


# what a sysid fit must rest on to compensate with (--compensate): the usable transitions it fitted (``samples``) and
# its velocity residual relative to the RMS speed (``residual_rel``). The fit that halved chain_fast's error on the
# realistic virtual rig came from 50 episodes (~1 000 transitions) at a 33 % residual (BENCHMARKS.md, session 10);
# one from 5 episodes (37 transitions, 35 %) made it 7x worse: its delay and gains are noise.
MIN_SYSID_TRANSITIONS = 200  # 10 episodes of 20 steps
MAX_SYSID_RESIDUAL = 0.5
SYSID_KEYS = ("alpha", "beta", "field_gain", "samples", "residual_rel")


def check_compensation(path: str | Path, what: str = "--compensate") -> dict:
    """A ``microbot sysid`` result (``sysid.json``) to compensate the loop's delay with (``eval --rig --compensate``,
    ``microbot.apps.rig.compare``) that rests on enough data to act on: at least ``MIN_SYSID_TRANSITIONS``
    transitions fitted and a residual of at most ``MAX_SYSID_RESIDUAL`` of the RMS speed; returns the fit. A
    UserError (one line starting with ``what`` and the file; exit 2) otherwise, before the rig is touched."""
    path = Path(path)
    where = f"{what} {path}"
    if not path.is_file():
        raise UserError(f"{where}: no such file (microbot sysid writes sysid.json)")
    try:
        fit = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise UserError(f"{where}: not a microbot sysid result (not JSON: {e})") from None
    missing = [k for k in SYSID_KEYS if not isinstance(fit, dict) or k not in fit]
    if missing:
        raise UserError(f"{where}: not a microbot sysid result (no {', '.join(missing)}); microbot sysid writes "
                        "sysid.json")
    _check_fit_values(fit, where)
    return fit


def _check_fit_values(fit: Mapping[str, Any], where: str) -> None:
    """A sysid fit's numbers: physical, from enough transitions, with a small enough residual (see above)."""
    try:
        alpha, beta, n, rel = float(fit["alpha"]), float(fit["beta"]), int(fit["samples"]), float(fit["residual_rel"])
        gains = [float(g) for g in fit["field_gain"]]
        delay = float((fit.get("extra") or {}).get("latency_steps", 0.0))
    except (TypeError, ValueError):
        raise UserError(f"{where}: not a microbot sysid result (a value that is not a number)") from None
    if not all(math.isfinite(v) for v in (alpha, beta, rel, delay, *gains)) or not (alpha > 0 and beta < 0) \
            or not 0 <= delay <= 10:
        raise UserError(f"{where}: the fit is not physical (|m|/s = {alpha:.3g}, (B - W)/s = {beta:.3g}, delay "
                        f"{delay:g} periods)")
    if n < MIN_SYSID_TRANSITIONS:
        raise UserError(f"{where}: the fit rests on {n} transitions, fewer than the {MIN_SYSID_TRANSITIONS} it needs "
                        "to compensate with (its delay and gains would be noise): fit a longer log, e.g. the "
                        f"episodes of microbot eval POLICY --rig ... (eval.n >= {-(-MIN_SYSID_TRANSITIONS // 20)})")
    if rel > MAX_SYSID_RESIDUAL:
        raise UserError(f"{where}: the fit's residual is {rel:.0%} of the RMS speed, above the "
                        f"{MAX_SYSID_RESIDUAL:.0%} it may have to compensate with (the model does not explain the "
                        "motion): fit a log with more excitation")
