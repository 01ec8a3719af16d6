"""The fresh critic's warm-up before PPO moves the actor (``ppo.critic_warmup_frames``, with ``init_from`` a policy
without a critic, e.g. a zoo entry): the actor held fixed, the critic fitted on its own batches, so the first
advantages do not undo what the actor knows. On the rig it runs in a simulation of the policy's world (no rig
time). A signal stops it after its current batch; the state it returns lets ``--resume`` take the rest."""
from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial

import torch
from torchrl.collectors import Collector
from tqdm import tqdm

from microbot.control.ppo import fit_critic
from microbot.recipes import TrainConfig
from microbot.task import build_env

WARMUP_REPORT_S = 5.0  # the critic's warm-up says how far it is at most this often (and at its end)


def warm_up(cfg: TrainConfig, env, actor, critic, gae, device: torch.device, seed: int, flag: dict, rig=None,
            done: dict | None = None) -> dict:
    """The fresh critic's warm-up (``warm_critic``): in ``env`` itself in the sim; on the rig in a simulation of
    the policy's world (``rig.warmup_worlds`` worlds; no rig time). A signal (``flag``'s) stops it after its current
    batch (``stopped`` in what it returns; ``--resume`` goes on from ``done``'s frames)."""
    stop = partial(flag.get, "raised")
    if rig is None:
        return warm_critic(cfg, env, actor, critic, gae, device, stop=stop, done=done, report=tqdm.write)
    sim = build_env(cfg, device, num_worlds=cfg.rig.warmup_worlds, seed=seed + (done or {}).get("frames", 0))
    return warm_critic(cfg, sim, actor, critic, gae, device, stop=stop, done=done, report=rig.log,
                        where=" in the simulation", cost="; no rig time")


def warm_critic(cfg: TrainConfig, env, actor, critic, gae, device: torch.device, stop=None, done: dict | None = None,
                report: Callable[[str], None] | None = None, where: str = "", cost: str = "") -> dict:
    """Fit a fresh critic to ``actor`` (held fixed) on ``cfg.ppo.critic_warmup_frames`` frames of ``env`` (less
    ``done``'s frames, fitted before); returns the frames and the final mean squared error of the value targets.
    ``stop()`` true ends it after the current batch (``stopped: true``); ``report`` is told that it starts (``where``
    it runs, at what ``cost``) and how far it is every ``WARMUP_REPORT_S`` seconds."""
    frames_per_batch = env.batch_size.numel() * cfg.ppo.rollout_steps
    total, frames = cfg.ppo.critic_warmup_frames, int((done or {}).get("frames", 0))
    mse, stopped = float((done or {}).get("value_mse", float("nan"))), False
    if frames >= total:
        return {"frames": frames, "value_mse": mse}
    optim = torch.optim.Adam(critic.parameters(), lr=cfg.ppo.lr)
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total - frames,
                          device=device, storing_device=device, auto_register_policy_transforms=False)
    t0 = last = time.perf_counter()
    if report is not None:
        report(f"critic warm-up: fitting a fresh critic to the policy{where} ({total - frames} frames, "
               f"{env.batch_size.numel()} worlds{cost})")
    try:
        batches = iter(collector)
        while frames < total:  # a signal after the last batch stops nothing: the warm-up is whole
            if stop is not None and stop():
                stopped = True
                break
            batch = next(batches, None)
            if batch is None:
                break
            mse = fit_critic(batch, gae, critic, optim, cfg.ppo)
            frames += batch.numel()
            now = time.perf_counter()
            if report is not None and (now - last >= WARMUP_REPORT_S or frames >= total):
                last = now
                report(f"critic warm-up: {min(frames, total)}/{total} frames ({min(frames / total, 1):.0%}), value "
                       f"error {mse:.3g}, {now - t0:.0f} s")  # a batch may hold more frames than were asked for
    finally:
        collector.shutdown()
    return {"frames": frames, "value_mse": mse, **({"stopped": True} if stopped else {})}
