"""A curriculum stage = Compose(target sampler, StepCounter, terminations, reward terms, RewardSum, observation
builder) over a base env with the microbot spec. The paper's steps are recipe files (``recipes/stage*.yaml``)
filling ``StageConfig``."""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from torchrl.envs import Compose, EnvBase, RewardSum, StepCounter, Transform, TransformedEnv

from microbot import config
from microbot.curriculum.observations import ObservationBuilder, ObservationConfig
from microbot.curriculum.rewards import (
    DenseDistanceReward,
    FinalDistanceReward,
    LogProgressReward,
    ProgressReward,
    ROIExitPenalty,
)
from microbot.curriculum.targets import FixedDistanceTarget, TargetSampler, UniformTarget
from microbot.curriculum.terminations import ROIExitTermination

TARGETS = ("uniform", "plane", "fixed_distance")
REWARDS = ("dense", "final", "progress", "log_progress")


@dataclass
class StageConfig:
    """One curriculum stage (SI units; ``reward_scale`` in 1/m)."""

    max_steps: int = config.bounded(500, ge=1)  # control steps per episode
    target: str = "uniform"  # uniform | plane | fixed_distance
    target_z: float = -0.004  # m, plane of "plane" targets (paper: 1 mm above the floor at z = -5 mm)
    target_distance: float = config.bounded(4e-3, gt=0)  # m, for "fixed_distance"
    target_margin: float = config.bounded(0.0, ge=0)  # m, keep uniform targets this far inside the ROI faces
    # fixed_distance only: this share of the worlds draw their target within target_floor_band (m) of the target
    # region's bottom where the distance allows it (MRs starting within distance + band of it): the floor's targets
    # hold most of the misses of a policy trained on the sphere's uniform share (~7 % within 1 mm)
    target_floor_fraction: float = config.bounded(0.0, ge=0, le=1)
    target_floor_band: float = config.bounded(1e-3, gt=0)
    reward: str = "dense"  # dense (-d every step) | final (-d at the last step only) | progress (d_{t-1} - d_t)
    #                        | log_progress (ln((d_{t-1} + eps) / (d_t + eps)))
    reward_scale: float = config.bounded(100.0, gt=0)  # reward per metre of distance (log_progress: per e-fold)
    reward_epsilon: float = config.bounded(2e-5, gt=0)  # m, log_progress only: errors below this stop counting
    terminate_on_exit: bool = False
    exit_penalty: float = config.bounded(0.0, ge=0)  # a magnitude, subtracted on the step the MR leaves the ROI

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {self.target!r}")
        if self.target_floor_fraction > 0 and self.target != "fixed_distance":
            raise ValueError(f"target_floor_fraction is for fixed_distance targets, not {self.target!r}")
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")


def target_sampler(cfg: StageConfig) -> TargetSampler:
    if cfg.target == "fixed_distance":
        return FixedDistanceTarget(cfg.target_distance, floor_fraction=cfg.target_floor_fraction,
                                   floor_band=cfg.target_floor_band)
    if cfg.target == "plane":
        return UniformTarget(z=cfg.target_z, margin=cfg.target_margin)
    return UniformTarget(margin=cfg.target_margin)


def stage_transforms(cfg: StageConfig, target: TargetSampler | None = None) -> list[Transform]:
    """The stage's transforms in order: target sampler (``target`` replaces the configured one), step counter,
    terminations, reward terms, episode return."""
    transforms = [target or target_sampler(cfg), StepCounter(max_steps=cfg.max_steps)]
    if cfg.terminate_on_exit:
        transforms.append(ROIExitTermination())
    reward = {"dense": DenseDistanceReward, "final": FinalDistanceReward, "progress": ProgressReward,
              "log_progress": partial(LogProgressReward, epsilon=cfg.reward_epsilon)}[cfg.reward]
    transforms.append(reward(cfg.reward_scale))
    if cfg.exit_penalty > 0:
        transforms.append(ROIExitPenalty(cfg.exit_penalty))
    transforms.append(RewardSum())
    return transforms


def make_stage(env: EnvBase, cfg: StageConfig, observation: ObservationConfig | None = None,
               target: TargetSampler | None = None, before: list[Transform] = ()) -> TransformedEnv:
    """Wrap ``env`` (SimEAS or RealEAS) into the stage ``cfg`` describes, the policy's observation built last
    from ``observation``'s terms (default: MR and target position). ``before``: transforms that run first (domain
    randomisation); ``target`` replaces the stage's target sampler."""
    transforms = [*before, *stage_transforms(cfg, target), ObservationBuilder(observation)]
    return TransformedEnv(env, Compose(*transforms))
