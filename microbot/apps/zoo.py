"""Adding a trained run to the policy zoo (``microbot policies add``): its actor weights, and a card that records how
it was made and what it does on held-out targets, evaluated here and now (see ``microbot.runs.zoo`` for the entry).

The source is a run folder, a chain folder (every stage is kept: the curriculum figures evaluate each stage on its
own task), one stage of a chain (that stage and the ones before it), or a run packed by ``benchmarks/pack_runs.py``
(``.tar.gz``). Only finished runs (``checkpoints/final.pt``) are taken. The entry is written to a temporary folder
and renamed into place, so a failure leaves no half-written entry.

Re-evaluating entries (``microbot policies evaluate``, :func:`reevaluate`): when the task changes (e.g. how targets
are sampled), an entry's held-out evaluation is run again with the config on its card and the card's ``eval``
replaced; the previous one is kept, in order, in ``eval_history`` (each with when it was replaced and by which
commit), and the new one says how it was made (``reevaluated``). The weights are not touched.
"""
from __future__ import annotations

import shutil
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, is_dataclass, replace
from pathlib import Path

import torch

from microbot.apps.evaluation.evaluate import final_distances, time_to_target
from microbot.apps.reproduce.base import final_folder, stage_folders
from microbot.control import make_actor
from microbot.errors import CheckpointError, RunDirError
from microbot.files.jsonio import read_json, write_json
from microbot.files.zoo_cards import check_eval_n
from microbot.recipes import TrainConfig
from microbot.runs import actor_from, checkpoint_config, load_checkpoint, provenance, zoo
from microbot.task import resolve_device

HISTORY_KEYS = ("frames", "wall_s", "final_distance_um", "lr")  # per training batch, kept on the card


@contextmanager
def unpacked(source: Path) -> Iterator[Path]:
    """``source`` as a folder: itself, or a packed ``.tar.gz`` unpacked into a temporary folder (its one run)."""
    source = Path(source)
    if source.is_dir():
        yield source
        return
    if not source.is_file() or not tarfile.is_tarfile(source):
        raise CheckpointError(f"{source}: neither a run folder nor a packed run (.tar.gz)")
    with tempfile.TemporaryDirectory(prefix="microbot-zoo-") as tmp:
        with tarfile.open(source) as tar:
            tar.extractall(tmp, filter="data")
        tops = [p for p in Path(tmp).iterdir() if p.is_dir()]
        if len(tops) != 1:
            raise CheckpointError(f"{source}: a packed run holds one run folder, this one {len(tops)}")
        yield tops[0]


def stage_runs(folder: Path) -> list[Path]:
    """The finished run folders that make the policy, in training order (a chain's stages; else the run itself)."""
    last = final_folder(folder)
    if last is None:
        raise CheckpointError(f"{folder}: no finished run here (checkpoints/final.pt, or a chain whose last stage "
                              "has one)")
    runs = stage_folders(last)
    runs = runs[: runs.index(last) + 1] if last in runs else [last]
    unfinished = [r.name for r in runs if not (r / "checkpoints" / "final.pt").is_file()]
    if unfinished:
        raise CheckpointError(f"{folder}: stage(s) {', '.join(unfinished)} did not finish")
    return runs


def _history(summary: dict) -> list[dict]:
    rows = summary.get("history") or []
    return [{k: row[k] for k in HISTORY_KEYS if k in row} for row in rows]


def _stage_card(run: Path, ck: dict, cfg: TrainConfig, file: str, path: Path) -> dict:
    summary = read_json(run / "summary.json") or {}
    return {"name": cfg.name, "run": run.name, "file": file, "sha256": zoo.sha256(path),
            "bytes": path.stat().st_size, "frames": ck["state"].get("frames"), "wall_s": ck["state"].get("wall_s"),
            "device": summary.get("device"), "device_name": summary.get("device_name"),
            "physics": _engine(cfg, summary.get("device")),
            "train_final_distance_um_last": summary.get("train_final_distance_um_last"),
            "provenance": summary.get("provenance"), "history": _history(summary), "config": ck["config"]}


def _engine(cfg: TrainConfig, device: str | None) -> str | None:
    """The physics engine that trained a stage (``env.backend`` resolved for its device): warp or mujoco."""
    return cfg.env.engine(torch.device(device).type) if device else None


def _save_weights(state: dict, path: Path) -> None:
    torch.save({k: v.detach().cpu().contiguous() for k, v in state.items()}, path)
    if path.stat().st_size > zoo.MAX_BYTES:
        raise CheckpointError(f"{path.name}: {path.stat().st_size / 1e6:.2f} MB of weights, above the zoo's "
                              f"{zoo.MAX_BYTES / 1e6:.0f} MB per file")


def held_out(cfg: TrainConfig, state: dict, device: torch.device) -> dict:
    """The policy's held-out evaluation as the card records it: ``eval.n`` deterministic episodes of the run's own
    evaluation task with the held-out seed ``eval.seed`` (final error: mean, std, median, p95, max; the share
    within 50 µm), the untrained actor's mean on the same targets, and the time to a 4-mm target."""
    t0 = time.perf_counter()
    actor = actor_from(cfg, state, device)
    torch.manual_seed(cfg.seed)
    untrained = make_actor(cfg.ppo, device, in_features=cfg.env.obs.width)
    um = final_distances(cfg, actor, device).cpu().double() * 1e6
    um0 = final_distances(cfg, untrained, device).cpu().double() * 1e6
    ttt = time_to_target(cfg, actor, device)
    n = int(um.numel())
    within = int((um < 50).sum())
    return {
        "n": n, "seed": cfg.eval.seed, "target": cfg.eval.target, "distance_m": cfg.eval.distance,
        "steps": cfg.eval.steps, "control_period_s": cfg.env.control_period,
        "obs_noise_std_m": cfg.env.obs_noise_std, "obs_quantum_m": cfg.env.obs_quantum,
        "device": str(device), "machine": provenance.machine(device),
        "final_distance_um": {"mean": round(float(um.mean()), 2), "std": round(float(um.std()), 2),
                              "median": round(float(um.median()), 2), "p95": round(float(um.quantile(0.95)), 2),
                              "max": round(float(um.max()), 2)},
        "within_50um": {"count": within, "n": n, "fraction": round(within / n, 4)},
        "untrained_final_distance_um_mean": round(float(um0.mean()), 1),
        "time_to_target": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in ttt.items()
                           if not k.startswith(("curve_", "t_s"))} | {
            "distance_m": 4e-3, "episodes": n, "steps": len(ttt["t_s"]), "rise_threshold": "10 % of 4 mm",
            "reach_radius_m": cfg.eval.reach_radius},
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def add(source: str | Path, name: str, into: Path | None = None, n: int | None = None, device: str | None = None,
        overwrite: bool = False, log: Callable[[str], None] = print) -> Path:
    """Make the zoo entry ``name`` in ``into`` (default: the zoo) from the run ``source``; returns its folder."""
    zoo.check_name(name)
    into = Path(into) if into is not None else zoo.root()
    dest = into / name
    if dest.exists() and not overwrite:
        raise RunDirError(f"{dest} already exists: choose another --name, or replace it with --overwrite")
    check_eval_n(n)
    with unpacked(Path(source)) as folder:
        runs = stage_runs(folder)
        cks = [load_checkpoint(r, "cpu") for r in runs]
        cfgs = [checkpoint_config(ck, str(r)) for ck, r in zip(cks, runs)]
        into.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=into))
        try:
            stages = []
            for k, (run, ck, cfg) in enumerate(zip(runs, cks, cfgs)):
                file = zoo.POLICY_FILE if k == len(runs) - 1 else f"stage{k + 1}.pt"
                _save_weights(ck["actor"], tmp / file)
                stages.append(_stage_card(run, ck, cfg, file, tmp / file))
            cfg = cfgs[-1] if n is None else replace(cfgs[-1], eval=replace(cfgs[-1].eval, n=n))
            dev = resolve_device(device or cfg.env.device)
            log(f"evaluating {name} on {cfg.eval.n} held-out targets ({dev}) ...")
            card = _card(name, source, stages, cfg, held_out(cfg, cks[-1]["actor"], dev))
            write_json(tmp / zoo.CARD, card)
            zoo.read_checkpoint(tmp / zoo.POLICY_FILE)  # the entry reads back as a policy
            tmp.chmod(0o755)  # mkdtemp's folder is private; an entry is read by everyone
            if dest.exists():
                shutil.rmtree(dest)
            tmp.rename(dest)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return dest


def _card(name: str, source: str | Path, stages: list[dict], cfg: TrainConfig, evaluation: dict) -> dict:
    first = stages[0].get("provenance") or {}
    frames = sum(s["frames"] or 0 for s in stages)
    wall = sum(s["wall_s"] or 0.0 for s in stages)
    return {
        "format": zoo.FORMAT, "name": name,
        "policy": {"file": zoo.POLICY_FILE, "observation": list(cfg.env.obs.terms),
                   "observation_layout": [list(t) for t in cfg.env.obs.layout()],
                   "observation_width": cfg.env.obs.width,
                   "field_model": cfg.env.field_model, "mr": _plain(cfg.env.mr), "i_max_a": cfg.env.i_max,
                   "control_period_s": cfg.env.control_period, "hidden": list(cfg.ppo.hidden)},
        "training": {"recipe": first.get("recipe", stages[-1]["name"]), "overrides": first.get("overrides"),
                     "algo": cfg.algo,
                     "seed": cfg.seed, "stages": [s["name"] for s in stages], "frames": frames,
                     "wall_s": round(wall, 1), "frames_per_s": round(frames / wall) if wall > 0 else None,
                     "device": stages[-1]["device"], "device_name": stages[-1]["device_name"],
                     "physics": stages[-1]["physics"], "machine": first.get("machine"),
                     "versions": first.get("versions"),
                     "commit": first.get("commit"), "started": first.get("started"), "argv": first.get("argv"),
                     "provenance_recorded": bool(first)},
        "eval": evaluation,
        "added": {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "source": Path(source).name, "argv": list(sys.argv),
                  "versions": provenance.versions(), "commit": provenance.commit()},
        "stages": [{k: v for k, v in s.items() if k != "provenance"} for s in stages],
    }


@dataclass(frozen=True)
class Entry:
    """A zoo entry read for its re-evaluation: its folder, card, the policy's weights (checked against the card) and
    the config it was trained with."""

    folder: Path
    card: dict
    actor: dict
    cfg: TrainConfig


def read_entry(ref: str, into: Path | None = None) -> Entry:
    """The entry ``ref`` (NAME or zoo:NAME) of the zoo ``into`` (default: the zoo); a CheckpointError naming it if it
    is missing, its card or weights unreadable, or its config not valid here."""
    folder = zoo.entry_dir(ref, into)
    card = zoo.read_card(folder)
    if not isinstance(card.get("eval"), dict):
        raise CheckpointError(f"{folder / zoo.CARD}: holds no held-out evaluation to replace")
    ck = zoo.read_checkpoint(zoo.policy_file(folder))
    return Entry(folder, card, ck["actor"], checkpoint_config(ck, str(folder)))


def reevaluate(refs: Sequence[str], into: Path | None = None, n: int | None = None, device: str | None = None,
               log: Callable[[str], None] = print,
               done: Callable[[dict, dict], None] | None = None) -> list[Path]:
    """Run each entry's held-out evaluation again (:func:`held_out`, with the config on its card; ``n`` episodes,
    default the card's, on ``device``, default ``cpu``) and rewrite its card with the new ``eval``, the previous one
    appended to ``eval_history``. Every entry is read and checked before any is evaluated; each card is written
    whole once its own evaluation has finished (a failure leaves it as it was; the entries before it keep their new
    evaluation). ``done(old_card, new_card)`` is called after each. Returns the entries' folders."""
    check_eval_n(n)
    entries = list({e.folder: e for e in (read_entry(ref, into) for ref in refs)}.values())  # NAME = zoo:NAME
    dev = resolve_device(device or "cpu")
    engines = [_engine_on(e, dev) for e in entries]  # a backend that cannot run on dev is refused before any work
    for e, engine in zip(entries, engines):
        card = _reevaluated(e, dev, n, engine, log)
        write_json(e.folder / zoo.CARD, card)  # a temporary file beside the card, renamed over it
        if done is not None:
            done(e.card, card)
    return [e.folder for e in entries]


def _engine_on(entry: Entry, device: torch.device) -> str:
    """The physics engine that evaluates ``entry`` on ``device``; a CheckpointError if its backend cannot run there."""
    try:
        return entry.cfg.env.engine(device.type)
    except ValueError as e:
        raise CheckpointError(f"{entry.folder.name}: {e}") from None


def _reevaluated(entry: Entry, device: torch.device, n: int | None, engine: str,
                 log: Callable[[str], None]) -> dict:
    """``entry``'s card with a new held-out evaluation in ``eval`` and the previous one at the end of
    ``eval_history``."""
    n = n or entry.card["eval"].get("n") or entry.cfg.eval.n
    cfg = replace(entry.cfg, eval=replace(entry.cfg.eval, n=n))
    log(f"re-evaluating {entry.card['name']} on {n} held-out targets ({device}, {engine}) ...")
    evaluation = held_out(cfg, entry.actor, device)
    when, commit = time.strftime("%Y-%m-%dT%H:%M:%S%z"), provenance.commit()
    evaluation["reevaluated"] = {"date": when, "commit": commit, "argv": list(sys.argv),
                                 "versions": provenance.versions(), "physics": engine}
    kept = {**entry.card["eval"], "replaced": when, "replaced_by_commit": commit}
    card: dict = {}
    for key, value in entry.card.items():  # the card's order kept, the history right after the evaluation
        if key == "eval":
            card["eval"], card["eval_history"] = evaluation, [*entry.card.get("eval_history", []), kept]
        elif key != "eval_history":
            card[key] = value
    return card


def _plain(obj) -> dict:
    return asdict(obj) if is_dataclass(obj) else dict(obj)
