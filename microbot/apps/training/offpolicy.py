"""Off-policy training (``algo: sac | td3 | crossq | redq``): TorchRL's Collector fills a replay buffer
(``ReplayBuffer`` over a ``LazyTensorStorage``; n-step returns through ``MultiStepTransform``), and every collected
frame earns ``offpolicy.utd`` gradient steps of the algorithm's TorchRL loss (``microbot.control.offpolicy``).

The run folder, checkpoints, signals, summary.json, TensorBoard scalars and the MCAP log are PPO's
(``microbot.apps.training.train``, whose ``train`` calls :func:`learn` as its learner): the same files with the same
keys; a
history row adds ``grad_steps`` and the learner's losses. A checkpoint holds the actor (the same module and weights
layout as PPO's, which is all the zoo and the apps read), the loss module's state (critics, target critics, the
entropy coefficient) under ``learner``, and the optimiser. On SIGTERM or SIGINT the replay buffer is written too
(``checkpoints/replay.pt``, tagged with its frame count), so ``--resume`` continues with the same transitions; a
resume from a checkpoint without a matching buffer (a crash) refills it from the current policy.
"""
from __future__ import annotations

import math
import signal
import time
import warnings
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import MultiStepTransform
from tqdm import tqdm

from microbot import config
from microbot import spec as S
from microbot.apps.training.records import close_all, mcap_logger, record_batch, tensorboard, write_summary
from microbot.apps.training.train import Interrupted, TrainingDiverged, _finite, _history_row, _stop_on_signals
from microbot.control.offpolicy import (
    exploration_policy,
    make_loss,
    make_optimizer,
    make_qvalue,
    make_update,
    set_lr,
    summarise_std,
    training_actor,
)
from microbot.control.ppo import make_actor
from microbot.errors import ConfigError
from microbot.files import atomic
from microbot.recipes import TrainConfig
from microbot.runs import checkpoint_config, load_checkpoint, load_widened, save_atomic
from microbot.task import build_env

REPLAY_FILE = "replay.pt"
# what a transition keeps: the step's observation and action, the next observation, reward and end flags
KEYS = (S.OBS_KEY, S.ACTION_KEY, ("next", S.OBS_KEY), ("next", "reward"), ("next", "done"), ("next", "terminated"),
        ("next", "truncated"))
ENDED = "terminated_at_window_end"
METRICS = ("loss_qvalue", "loss_actor", "alpha", "entropy")


class Learner:
    """The networks, loss, optimiser, replay buffer and update of one off-policy run (``cfg.algo``)."""

    def __init__(self, cfg: TrainConfig, device: torch.device):
        op, width = cfg.offpolicy, cfg.env.obs.width
        self.cfg, self.op = cfg, op
        self.actor = make_actor(cfg.ppo, device, width)  # what is saved and deployed
        self.trained = training_actor(self.actor, op, cfg.ppo.hidden, cfg.ppo.log_std_init)  # its mean is actor's
        self.loss = make_loss(cfg.algo, self.trained, make_qvalue(op, cfg.algo, device, width), op)
        self.optim = make_optimizer(cfg.algo, self.loss, op)
        self.update = make_update(cfg.algo, self.loss, self.optim, op)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(op.buffer_size, device=device), batch_size=op.batch_size)
        self.n_step = MultiStepTransform(op.n_step, op.gamma) if op.n_step > 1 else None
        self.policy = exploration_policy(cfg.algo, self.trained, op)

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "learner": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def resume(self, ck: dict) -> None:
        """Continue from a checkpoint of this algorithm: actor, critics and targets, entropy coefficient, Adam."""
        self.actor.load_state_dict(ck["actor"])
        self.loss.load_state_dict(ck["learner"])
        self.optim.load_state_dict(ck["optim"])

    def start_from(self, ck: dict, where: str) -> None:
        """``init_from``: the checkpoint's actor (mapped onto this run's observation terms); its critics and entropy
        coefficient too when it was trained by the same algorithm on the same observation, else they start afresh."""
        was = checkpoint_config(ck, where)
        src, dst = was.env.obs.layout(), self.cfg.env.obs.layout()
        load_widened(self.actor, ck["actor"], src, dst)
        def learner(c: TrainConfig, layout) -> tuple:
            o = c.offpolicy
            return c.algo, layout, list(o.critic_hidden), o.num_critics, o.state_std, list(c.ppo.hidden)

        same = learner(was, src) == learner(self.cfg, dst)
        if same and "learner" in ck:
            self.loss.load_state_dict(ck["learner"])  # its actor is the checkpoint's actor, loaded above

    def add(self, batch) -> int:
        """Put a collected batch ``[W, T]`` into the buffer (as n-step transitions if ``n_step`` > 1); returns how
        many transitions went in."""
        data = batch.select(*KEYS)
        if self.n_step is not None:
            # the transform gathers every "next" entry from the window's last step except the end flags; a copy of
            # ``terminated`` under another name is gathered, so a window that ends on an ROI exit is not bootstrapped
            data.set(("next", ENDED), data.get(("next", "terminated")))
            data = self.n_step.inv(data)
            if data is None:  # the transform still holds fewer than n_step steps of every world
                return 0
            data.set(("next", "terminated"), data.get(("next", ENDED)))
            del data["next", ENDED]
        data = data.reshape(-1)
        self.buffer.extend(data)
        return data.numel()

    def learn(self, steps: int, first: int) -> tuple[dict, bool]:
        """``steps`` gradient steps (numbered from ``first``, for the actor's delay): the mean of each metric (NaN
        where none was computed) and whether every loss computed was finite."""
        sums: dict[str, list[float]] = {}
        sample = None
        for k in range(steps):
            sample = self.buffer.sample()
            for key, v in self.update(sample, first + k).items():
                sums.setdefault(key, []).append(v)
        if sample is not None:
            summarise_std(self.actor, self.trained, sample[S.OBS_KEY])
        finite = all(math.isfinite(v) for key in ("loss_qvalue", "loss_actor") for v in sums.get(key, []))
        means = {k: sum(sums[k]) / len(sums[k]) if k in sums else float("nan") for k in METRICS}
        means["action_std"] = self.actor.module[0].module.log_std.detach().exp().mean().item()
        return means, finite

    def save_replay(self, path: Path, frames: int) -> None:
        save_atomic({"frames": frames, "buffer": self.buffer.state_dict()}, path)

    def load_replay(self, path: Path, frames: int) -> bool:
        """The buffer written with the checkpoint of ``frames`` frames, if there is one; whether it was loaded."""
        if not path.is_file():
            return False
        saved = torch.load(path, map_location="cpu", weights_only=True)  # plain data only
        if saved.get("frames") == frames:
            self.buffer.load_state_dict(saved["buffer"])
        path.unlink()  # loaded or stale: the next stop writes its own
        return saved.get("frames") == frames


def learn(cfg: TrainConfig, device: torch.device, run: Path, start: dict, progress: bool, origin: dict,
          live: str | None = None) -> Path:
    """The off-policy training proper (``microbot.apps.training.train.train``'s learner): the same run folder,
    checkpoints,
    summary and logs as PPO's ``_train``."""
    torch.manual_seed(cfg.seed)
    env = build_env(cfg, device, num_worlds=cfg.env.num_worlds, seed=cfg.seed)
    atomic.write_text(run / "config.yaml", config.to_yaml(cfg))
    learner = Learner(cfg, device)
    state = {"frames": 0, "batches": 0, "grad_steps": 0, "grad_debt": 0.0, "wall_s": 0.0, "history": [],
             "log_s": 0.0, "segments": 0}
    if "resume" in start:
        learner.resume(start["resume"])
        state.update(start["resume"]["state"])
        if not learner.load_replay(run / "checkpoints" / REPLAY_FILE, state["frames"]):
            warnings.warn(f"no replay buffer saved at {state['frames']} frames: it refills from the policy",
                          stacklevel=2)
    elif "init" in start:
        learner.start_from(start["init"], cfg.init_from)

    def checkpoint(name: str) -> None:
        if not _finite(learner.loss):
            raise TrainingDiverged(f"non-finite weights after {state['frames']} frames: kept the last good "
                                   f"checkpoint in {run / 'checkpoints'}")
        save_atomic({**learner.state_dict(), "state": state, "config": config.to_container(cfg)},
                    run / "checkpoints" / name)

    tb = tensorboard(cfg, run)
    mcap = mcap_logger(cfg, run, env, resume="resume" in start, live=live)
    stopped = 0
    closers = [mcap.close if mcap is not None else None, tb.close if tb is not None else None,
               lambda: write_summary(cfg, run, state, device, origin, interrupted=bool(stopped),
                                      live=mcap.live_stats if mcap is not None else None)]
    try:
        with _stop_on_signals() as flag:
            _loop(cfg, env, learner, state, checkpoint, tb, mcap, progress, device, flag)
            stopped = flag["signum"]
        state["segments"] = mcap.segment_count if mcap is not None else state["segments"]
        checkpoint("latest.pt")
        if stopped:
            learner.save_replay(run / "checkpoints" / REPLAY_FILE, state["frames"])
        else:
            checkpoint("final.pt")
    except BaseException:
        close_all(closers, quiet=True)
        raise
    close_all(closers, quiet=False)
    if stopped:
        raise Interrupted(f"stopped by {signal.Signals(stopped).name} after {state['frames']} frames; "
                          f"continue with microbot train --resume {run}", stopped)
    return run


def _loop(cfg: TrainConfig, env, learner: Learner, state: dict, checkpoint, tb, mcap, progress: bool,
          device: torch.device, flag: dict) -> None:
    """Collect-store-learn iterations until ``offpolicy.total_frames`` (or a signal sets ``flag``)."""
    op = cfg.offpolicy
    per_batch = cfg.env.num_worlds * op.steps_per_batch
    remaining = max(op.total_frames - state["frames"], 0)
    if remaining == 0:
        return
    collector = Collector(env, learner.policy, frames_per_batch=per_batch,
                          total_frames=-(-remaining // per_batch) * per_batch, device=device, storing_device=device,
                          init_random_frames=max(op.init_random_frames - state["frames"], 0),
                          auto_register_policy_transforms=False)
    bar = tqdm(total=op.total_frames, initial=state["frames"], unit="frames", unit_scale=True, disable=not progress,
               dynamic_ncols=True)
    t_prev = time.perf_counter()
    try:
        for batch in collector:
            t_learn = time.perf_counter()
            lr = op.lr * (max(1.0 - state["frames"] / op.total_frames, 0.0) if op.anneal_lr else 1.0)
            set_lr(learner.optim, op, lr / op.lr)
            learner.add(batch)
            state["frames"] += batch.numel()
            steps = _grad_steps(op, state, batch.numel())
            metrics, finite = learner.learn(steps, state["grad_steps"])
            state["grad_steps"] += steps
            if not finite:
                raise TrainingDiverged(f"non-finite loss after {state['frames']} frames ({metrics}): kept the last "
                                       "good checkpoint (checkpoints/latest.pt)")
            collector.update_policy_weights_()
            now = time.perf_counter()
            state["batches"] += 1
            state["wall_s"] += now - t_prev
            row = _history_row(batch, state, lr, t_learn - t_prev, now - t_learn,
                               {**metrics, "grad_steps": state["grad_steps"]})
            record_batch(cfg, state, row, batch, tb, mcap, checkpoint)
            bar.update(batch.numel())
            bar.set_postfix(final_um=f"{row['final_distance_um']:.0f}", grads=state["grad_steps"])
            t_prev = time.perf_counter()
            flag["signum"] = flag["raised"]
            if flag["signum"]:
                break
    finally:
        bar.close()
        collector.shutdown()


def _grad_steps(op, state: dict, frames: int) -> int:
    """Gradient steps this batch earns: ``utd`` per frame once ``init_random_frames`` are in (the fraction left
    over carries to the next batch, and over a resume)."""
    if state["frames"] < op.init_random_frames:
        return 0
    state["grad_debt"] += frames * op.utd
    steps = int(state["grad_debt"])
    state["grad_debt"] -= steps
    return steps


def check_resumable(cfg: TrainConfig, run: Path) -> None:
    """``--resume RUN`` continues with the algorithm that made it (a one-line error otherwise)."""
    path = Path(run) / "checkpoints" / "latest.pt"
    if not path.is_file():
        return  # train's own check says what is missing
    was = load_checkpoint(path).get("config", {}).get("algo", "ppo")
    if was != cfg.algo:
        raise ConfigError(f"algo: --resume {run}: the run was trained with {was}, this recipe says "
                                 f"{cfg.algo} (set algo={was})")

