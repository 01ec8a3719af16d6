"""``train(cfg, ...)`` with the learner ``cfg.algo`` names: PPO (``microbot.apps.train``) or an off-policy learner
(``microbot.apps.train_offpolicy``: sac, td3, crossq, redq). Both write the same run folder and end in the same actor,
so chains, evaluation, the zoo and every app take either. The commands, chains and the reproduction train through
here."""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from microbot.apps import train_offpolicy
from microbot.apps.train import train as train_ppo
from microbot.errors import ConfigError
from microbot.recipes import TrainConfig
from microbot.runs import distributed


def train(cfg: TrainConfig, run: Path | None = None, resume: bool = False, progress: bool = True,
          overwrite: bool = False, origin: dict | None = None,
          on_run_dir: Callable[[Path], None] | None = None, live: str | None = None) -> Path:
    """Train ``cfg`` with its ``algo``; the arguments are ``microbot.apps.train.train``'s. A resumed run continues
    with the algorithm that made it; an off-policy learner runs in one process (torchrun: PPO only)."""
    kwargs = {"run": run, "resume": resume, "progress": progress, "overwrite": overwrite, "origin": origin,
              "on_run_dir": on_run_dir, "live": live}
    if resume and run is not None:
        train_offpolicy.check_resumable(cfg, Path(run))
    if cfg.algo == "ppo":
        return train_ppo(cfg, **kwargs)
    if distributed.world_size() > 1:
        raise ConfigError(f"algo: {cfg.algo} trains in one process; under torchrun only ppo runs")
    return train_ppo(cfg, **kwargs, learner=train_offpolicy.learn)
