"""Envs built from a run's config: the simulated EAS with its curriculum stage, domain randomisation and the
policy's observation; plain envs for the apps (follower, navigation) with the same observation; the evaluation
stage of a run."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import torch
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv

from microbot.curriculum import DomainRandomization, ObservationBuilder, ObservationConfig, StageConfig, make_stage
from microbot.curriculum.targets import TargetSampler
from microbot.envs import SimEAS
from microbot.errors import UserError
from microbot.recipes import EnvConfig, TrainConfig


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA if there is one), ``cpu``, ``cuda`` or ``cuda:N``; a UserError if that device is not here."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"device {name!r}: not a device (use auto, cpu, cuda or cuda:N)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f"device {name!r}: torch sees no CUDA device on this machine (use cpu or auto)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif device.type != "cpu":
        raise UserError(f"device {name!r}: only cpu and cuda are supported")
    return device


def make_sim(env: EnvConfig, device: torch.device | str, num_worlds: int | None = None,
             seed: int | None = None) -> SimEAS:
    """The simulated EAS of ``env`` (its physics, coils, camera, ROI) with ``num_worlds`` (default the config's)."""
    return SimEAS(num_worlds or env.num_worlds, device=device, config=env, seed=seed, roi=env.roi)


def sim_for(cfg: TrainConfig | None, *, field_model: str = "paper", scene: str | None = None, num_worlds: int = 1,
            seed: int = 0, device: torch.device | str = "cpu") -> SimEAS:
    """The simulated EAS an app runs a policy in: the run's own world if ``cfg`` is a trained run's config (its field
    model, camera, MR, control period; the full scene), else the defaults with ``field_model``; ``scene`` replaces
    the scene (navigation)."""
    env = cfg.env if cfg is not None else EnvConfig(field_model=field_model)
    env = replace(env, scene=scene or env.scene, wall_contacts=True, num_worlds=num_worlds, start_corner_fraction=0.0)
    return make_sim(env, device, num_worlds, seed)


def build_env(cfg: TrainConfig, device: torch.device | str, num_worlds: int | None = None, seed: int | None = None,
              stage: StageConfig | None = None, target: TargetSampler | None = None) -> TransformedEnv:
    """The training env of ``cfg``: SimEAS, then domain randomisation (if any), the curriculum stage (``stage``
    replaces ``cfg.stage``; ``target`` its target sampler), and the observation builder last."""
    seed = cfg.seed if seed is None else seed
    base = make_sim(cfg.env, device, num_worlds, seed)
    before = [DomainRandomization(cfg.randomize, seed=seed)] if cfg.randomize.active else []
    return make_stage(base, stage or cfg.stage, cfg.env.obs, target=target, before=before)


def with_observation(base: EnvBase, obs: ObservationConfig | None = None,
                     transforms: Sequence[Transform] = ()) -> TransformedEnv:
    """``base`` (SimEAS or RealEAS) with ``transforms`` (e.g. a target sampler), then the policy's observation."""
    return TransformedEnv(base, Compose(*transforms, ObservationBuilder(obs)))


def eval_stage(cfg: TrainConfig) -> StageConfig:
    """The held-out task of ``cfg.eval``: its targets and episode length, dense -d reward, no termination."""
    e = cfg.eval
    return StageConfig(max_steps=e.steps, target=e.target, target_distance=e.distance, reward="dense",
                       terminate_on_exit=False)


def evaluation_config(cfg: TrainConfig, stage: StageConfig | None = None) -> TrainConfig:
    """``cfg`` for evaluating on ``stage`` (default the eval stage): always the full scene (``env.wall_contacts``
    on) and the starts uniform in the ROI (``env.start_corner_fraction`` weights training's only); a run trained with
    domain randomisation is evaluated with it. The policy acts alone: no critic observation is built."""
    env = replace(cfg.env, wall_contacts=True, start_corner_fraction=0.0, obs=cfg.env.obs.policy())
    return replace(cfg, stage=stage or eval_stage(cfg), env=env)
