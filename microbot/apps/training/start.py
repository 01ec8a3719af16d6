"""What a training run starts from, checked before anything is written (or, on the rig, before the rig is
touched): the recipe against the rig (``check_rig``), the checkpoint to resume or to start from (``check_start``),
the starting policy's network shape taken where the command line set none (``adopt_start_shape``), all of a rig
run's checks in one call (``plan_start``, for ``microbot.apps.rig.train``), and every stage of a chain against the
policy it starts from (``check_stage_starts``, before the chain's first stage)."""
from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import torch

from microbot import config
from microbot.control.ppo import make_actor
from microbot.errors import ConfigError, RunDirError, UserError
from microbot.files.folders import check_run_dir
from microbot.recipes import ChainConfig, TrainConfig
from microbot.recipes.train import check_rig_stage
from microbot.runs import checkpoint_config, distributed, load_checkpoint, load_widened
from microbot.task import memory, resolve_device


def check_rig(cfg: TrainConfig, rig) -> None:
    """A rig recipe trains on a rig (and only there), in one process, one world."""
    if cfg.rig.enabled and rig is None:
        raise ConfigError(f"recipe {cfg.name!r} trains on the rig (rig.enabled): pass --rig virtual, or --rig PORT "
                          "--cameras TOP SIDE for a real one")
    if rig is not None and not cfg.rig.enabled:
        raise ConfigError(f"recipe {cfg.name!r} trains in the simulation: --rig needs a rig recipe (recipes/rig/, "
                          "rig.enabled=true)")
    if rig is not None and distributed.world_size() > 1:
        raise ConfigError("training on the rig runs in one process: not under torchrun")
    if cfg.rig.enabled:
        try:
            check_rig_stage(cfg)
        except ValueError as e:
            raise ConfigError(str(e)) from None


def plan_start(cfg: TrainConfig, run: Path | None, resume: bool, overwrite: bool) -> dict:
    """``train``'s checks of a rig run, for a caller that must finish them before it touches the rig
    (``microbot.apps.rig.train``): the recipe on a rig, the memory, the run folder and the checkpoint to start or
    resume from, checked against ``cfg``. Returns what ``train(planned=...)`` takes; nothing is written."""
    check_rig(cfg, rig=True)
    device = resolve_device(cfg.env.device)
    memory.check_training(cfg, device)
    check_run_dir(run, resume=resume, overwrite=overwrite)
    return check_start(cfg, run, resume, device)


def adopt_start_shape(cfg: TrainConfig, explicit: set[str] | frozenset[str] = frozenset()) -> TrainConfig:
    """``cfg`` with the starting policy's network shape (``init_from``'s ``ppo.hidden`` and ``env.obs``) where the
    command line set none (``explicit``: the dotted keys it set, e.g. ``{"ppo.hidden"}``): a recipe's own value is
    a default, the policy's shape is a fact. A shape set on the command line that differs from the policy's is a
    UserError naming both and the fix. Reads the checkpoint only (no rig, no simulator)."""
    if not cfg.init_from:
        return cfg
    src = checkpoint_config(load_checkpoint(cfg.init_from), cfg.init_from)

    def given(key: str) -> bool:
        return any(k == key or k.startswith(key + ".") for k in explicit)

    ppo, env = cfg.ppo, cfg.env
    if list(src.ppo.hidden) != list(cfg.ppo.hidden):
        if given("ppo.hidden"):
            raise UserError(f"init_from={cfg.init_from} has hidden layers {list(src.ppo.hidden)}, but ppo.hidden="
                            f"{list(cfg.ppo.hidden)} was given: drop ppo.hidden (the policy's shape is taken) or "
                            "start from a policy of that shape")
        ppo = replace(cfg.ppo, hidden=list(src.ppo.hidden))
    # the policy's observation is the policy's; what its critic saw is not part of its shape (the recipe's stays)
    obs = replace(src.env.obs, critic_terms=list(cfg.env.obs.critic_terms))
    if obs != cfg.env.obs and not given("env.obs"):
        env = replace(cfg.env, obs=obs)
    return cfg if (ppo is cfg.ppo and env is cfg.env) else replace(cfg, ppo=ppo, env=env)


def check_start(cfg: TrainConfig, run: Path | None, resume: bool, device: torch.device) -> dict:
    """The checkpoint to resume (``{"resume": ck}``) or to start from (``{"init": ck}``), checked against ``cfg``."""
    if resume:
        if run is None:
            raise UserError("--resume needs the run folder to continue")
        ck = load_checkpoint(Path(run) / "checkpoints" / "latest.pt", map_location=device)
        own = checkpoint_config(ck, str(run))
        was, now = own.env.obs.layout(), cfg.env.obs.layout()
        if was != now:
            raise UserError(f"--resume {run}: the run's policy observation is {was}, this recipe's is {now} "
                            "(check env.obs.terms)")
        was, now = own.env.obs.critic_layout(), cfg.env.obs.critic_layout()
        if was != now:
            raise UserError(f"--resume {run}: the run's critic observation is {was}, this recipe's is {now} "
                            "(check env.obs.critic_terms)")
        _refuse_finished(run, int(ck["state"]["frames"]), cfg.ppo.total_frames)
        _warn_changes(own, cfg, run)
        return {"resume": ck}
    if cfg.init_from:
        ck = load_checkpoint(cfg.init_from, map_location=device)
        own = checkpoint_config(ck, cfg.init_from)
        # a mismatch is an error now, not after the run folder exists (or the rig's time is spent)
        if not _fits(cfg, {k: v.cpu() for k, v in ck["actor"].items()}, own.env.obs.layout()):
            raise UserError(f"init_from={cfg.init_from}: its actor (hidden {list(own.ppo.hidden)}, observation "
                            f"{own.env.obs.terms}) does not fit this recipe's (ppo.hidden={list(cfg.ppo.hidden)}, "
                            f"env.obs.terms={cfg.env.obs.terms}): set ppo.hidden and env.obs.terms to the "
                            "policy's")
        return {"init": ck}
    return {}


def check_stage_starts(chain: ChainConfig, configs: list[TrainConfig]) -> None:
    """Every stage of ``chain`` (``configs``: ``stage_configs(chain)``) fits the policy it starts from, checked
    before the first stage trains (or a rig is opened): the first stage its ``init_from``, each later one the policy
    the stage before it trains (that stage's ``ppo.hidden`` and ``env.obs``; a later stage may add observation
    terms, not drop or resize one). A UserError naming the stage, what differs and the fix otherwise."""
    names = [f"stage {k + 1} ({stage})" for k, stage in enumerate(chain.chain)]
    if configs and configs[0].init_from:
        try:
            check_start(configs[0], None, False, torch.device("cpu"))
        except UserError as e:
            raise UserError(f"chain {chain.name!r}, {names[0]}: {e}") from None
    for k in range(1, len(configs)):
        was, cfg = configs[k - 1], configs[k]
        if not _fits(cfg, make_actor(was.ppo, "cpu", was.env.obs.width).state_dict(), was.env.obs.layout()):
            raise UserError(f"chain {chain.name!r}, {names[k]} starts from the policy of {names[k - 1]} (hidden "
                            f"{list(was.ppo.hidden)}, observation {_layout(was)}), which does not fit its own "
                            f"(ppo.hidden={list(cfg.ppo.hidden)}, observation {_layout(cfg)}): give every stage the "
                            "same ppo.hidden and env.obs (the chain's overrides, or key=value on the command line, "
                            "which every stage takes)")


def _fits(cfg: TrainConfig, actor: dict, layout: list[tuple[str, int]]) -> bool:
    """Whether an actor's weights ``actor`` (trained on observation ``layout``) load into ``cfg``'s actor, as
    ``train`` loads a starting policy (``load_widened``: terms may be added, not dropped or resized)."""
    try:
        load_widened(make_actor(cfg.ppo, "cpu", cfg.env.obs.width), actor, layout, cfg.env.obs.layout())
    except (RuntimeError, ValueError):
        return False
    return True


def _layout(cfg: TrainConfig) -> str:
    """``cfg``'s observation as a line shows it: its terms and their floats, e.g. ``[mr_pos 3, target_pos 3]``."""
    return "[" + ", ".join(f"{term} {n}" for term, n in cfg.env.obs.layout()) + "]"


def _warn_changes(own: TrainConfig, cfg: TrainConfig, run: Path) -> None:
    """A resume that trains on with other settings than the run's own says which (``microbot train --resume RUN``
    with no recipe keeps them all)."""
    changed = config.changes(own, cfg)
    if changed:
        warnings.warn(f"--resume {run}: this recipe changes {', '.join(changed)} from the run's own config; "
                      f"microbot train --resume {run} (no recipe) keeps the run's settings", stacklevel=3)


def _refuse_finished(run: Path, frames: int, total_frames: int) -> None:
    """A finished run (its ``final.pt`` written, ``total_frames`` reached) has nothing to resume: a RunDirError,
    before anything is written."""
    if frames >= total_frames and (Path(run) / "checkpoints" / "final.pt").is_file():
        raise RunDirError(f"--resume {run}: the run is finished ({frames} of ppo.total_frames={total_frames} "
                          "frames) and is left as it is; raise ppo.total_frames to train it further, or evaluate "
                          f"it with microbot eval {run}")
