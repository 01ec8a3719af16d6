"""Chains: curriculum stages trained one after another in one folder, each from the previous stage's final weights.

Every stage is resolved and validated (``microbot.recipes.stage_configs``) before the first one starts. The chain
folder holds one run folder per stage, ``<k>-<stage name>``; with ``resume`` finished stages are kept and the first
unfinished one continues from its latest checkpoint.
"""
from __future__ import annotations

import shlex
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from microbot.apps.rig_session import RigStopped
from microbot.apps.training.learners import train
from microbot.apps.training.start import check_stage_starts
from microbot.apps.training.train import Interrupted
from microbot.errors import RunDirError, WriteError
from microbot.live.session import LiveTarget
from microbot.recipes import ChainConfig, stage_configs
from microbot.runs import checkpoint_file, distributed, has_run, prepare_run_dir, space
from microbot.task import memory, resolve_device


def stage_dirs(chain_dir: Path, chain: ChainConfig) -> list[Path]:
    """The run folder of each stage of ``chain`` inside ``chain_dir``."""
    return [chain_dir / f"{k + 1}-{Path(name).name}" for k, name in enumerate(chain.chain)]


def train_chain(chain: ChainConfig, run: Path | None = None, resume: bool = False, progress: bool = True,
                overwrite: bool = False, origin: dict | None = None,
                on_run_dir: Callable[[Path], None] | None = None, live: LiveTarget | None = None, rig=None,
                planned: tuple | None = None) -> list[Path]:
    """Train a chain's stages in order; returns the stage run folders. Under ``torchrun`` rank 0 reads the folders
    and decides what is left to train, and every rank trains it. ``origin`` (the chain's ``recipe`` and
    ``overrides``) goes into each stage's provenance; ``on_run_dir`` is told the chain folder once it is made;
    ``live`` serves each stage's log live in turn (a ``LiveSession``: all on one server); ``rig``
    (``microbot.apps.rig.train.RigSession``) is where the stages with ``rig.enabled`` train (the others in the
    simulation). ``planned``: what ``plan_chain`` returned for
    these arguments (a caller that makes the folder before it opens the rig)."""
    configs, root, todo = planned or plan_chain(chain, run, resume, overwrite, on_run_dir)
    runs, previous = [], None
    for cfg, stage_dir, again in zip(configs, stage_dirs(root, chain), todo):
        if previous is not None:
            cfg = replace(cfg, init_from=str(previous / "checkpoints" / "final.pt"))
        if again is not None:
            fresh = (overwrite or resume) and not again  # resumed, a stage without a checkpoint starts again
            try:
                train(cfg, run=stage_dir, resume=again, progress=progress, overwrite=fresh,
                      origin=origin or {"recipe": chain.name, "overrides": None}, live=live,
                      rig=rig if cfg.rig.enabled else None)
            except WriteError as e:  # the chain folder is what --resume continues
                raise e.but(hint=space.resume_hint(stage_dir, chain=root,
                                                   recipe=(origin or {}).get("recipe") or chain.name)) from None
            except (Interrupted, RigStopped) as e:  # a stop says how to go on with the chain, not the stage
                raise _chain_stop(e, (origin or {}).get("recipe") or chain.name, root, rig) from None
        runs.append(stage_dir)
        previous = stage_dir
    return runs


def _chain_stop(e: Interrupted | RigStopped, recipe: str, root: Path, rig=None) -> Interrupted | RigStopped:
    """``e`` (a stage stopped by a signal or a rig fault) with its hint naming the chain's own resume:
    ``microbot train RECIPE --resume ROOT`` and the rig's flags, which goes on with the first unfinished stage."""
    flags = rig.spec.flags if rig is not None and getattr(rig, "spec", None) is not None else []
    return e.but(hint=f"continue with {shlex.join(['microbot', 'train', recipe, '--resume', str(root), *flags])}")


def plan_chain(chain: ChainConfig, run: Path | None, resume: bool, overwrite: bool,
               on_run_dir: Callable[[Path], None] | None = None) -> tuple[list, Path, list]:
    """The checks of ``train_chain`` (every stage's config, whether it fits in memory, whether it fits the policy it
    starts from), then the chain folder (made, told to ``on_run_dir``): ``(configs, root, todo)``, what
    ``train_chain(planned=...)`` takes."""
    configs = stage_configs(chain)  # every stage checked before anything is written
    for cfg in configs:  # and whether it fits in memory
        memory.check_training(cfg, distributed.rank_device(resolve_device(cfg.env.device)))
    check_stage_starts(chain, configs)  # and the policy each starts from (before a rig is opened)
    root, todo = distributed.on_main(_plan, chain, configs, run, resume, overwrite, on_run_dir)
    return configs, root, todo


def _plan(chain: ChainConfig, configs: list, run: Path | None, resume: bool, overwrite: bool, on_run_dir=None):
    """The chain folder (created) and, per stage, None (finished, kept by ``resume``) or whether to resume it."""
    if configs[0].init_from:
        checkpoint_file(configs[0].init_from)
    if run is not None and resume and not Path(run).is_dir():
        raise RunDirError(f"--resume {run}: no such chain folder")
    if run is not None and not resume and not overwrite and any(has_run(d) for d in stage_dirs(Path(run), chain)):
        raise RunDirError(f"{run} already holds this chain's runs: continue with --resume, or --overwrite")
    root = prepare_run_dir(run, chain.name, overwrite=overwrite) if not resume else Path(run)
    todo = []
    for stage_dir in stage_dirs(root, chain):
        done = (stage_dir / "checkpoints" / "final.pt").is_file()
        todo.append(None if resume and done else resume and (stage_dir / "checkpoints" / "latest.pt").is_file())
    if resume and all(t is None for t in todo):
        raise RunDirError(f"--resume {root}: every stage of the chain is finished, and it is left as it is; "
                          f"evaluate its last stage with microbot eval {stage_dirs(root, chain)[-1]}")
    if on_run_dir is not None:
        on_run_dir(root)
    return root, todo
