"""``train(cfg, ...)`` with the learner ``cfg.algo`` names: PPO (``microbot.apps.training.train``) or an off-policy
learner (``microbot.apps.training.offpolicy``: sac, td3, td3bc, crossq, redq). Both write the same run folder and end
in the same actor, so chains, evaluation, the zoo and every app take either. The commands, chains and the
reproduction train through here."""
from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import torch

from microbot.apps.training import offpolicy
from microbot.apps.training.train import train as train_ppo
from microbot.errors import ConfigError
from microbot.recipes import TrainConfig
from microbot.runs import distributed


def train(cfg: TrainConfig, run: Path | None = None, resume: bool = False, progress: bool = True,
          overwrite: bool = False, origin: dict | None = None,
          on_run_dir: Callable[[Path], None] | None = None, live: str | None = None, rig=None,
          planned: dict | None = None) -> Path:
    """Train ``cfg`` with its ``algo`` and ``threads``; the arguments are ``microbot.apps.training.train.train``'s. A
    resumed
    run continues with the algorithm that made it; an off-policy learner runs in one process (torchrun: PPO only),
    in the sim or on the rig (``rig``: one episode per batch, the coils off while it updates; ``planned``: what
    ``plan_start`` checked before the rig was opened)."""
    kwargs = {"run": run, "resume": resume, "progress": progress, "overwrite": overwrite, "origin": origin,
              "on_run_dir": on_run_dir, "live": live, "rig": rig, "planned": planned}
    if resume and run is not None:
        offpolicy.check_resumable(cfg, Path(run))
    if cfg.algo != "ppo" and distributed.world_size() > 1:
        raise ConfigError(f"algo: {cfg.algo} trains in one process; under torchrun only ppo runs")
    learner = None if cfg.algo == "ppo" else offpolicy.learn
    with torch_threads(cfg.threads):
        return train_ppo(cfg, **kwargs, learner=learner)


@contextmanager
def torch_threads(n: int):
    """torch's intra-op threads set to ``n`` (0: left as they are) while training, restored after."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
