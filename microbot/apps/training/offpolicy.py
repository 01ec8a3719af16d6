"""Off-policy training (``algo: sac | td3 | td3bc | crossq | redq``): TorchRL's Collector fills a replay buffer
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
import time
import warnings
from dataclasses import replace
from functools import partial
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import MultiStepTransform
from tqdm import tqdm

from microbot import config
from microbot import spec as S
from microbot.apps.rig_session import RIG_COUNTERS, RIG_FAULTS
from microbot.apps.training.records import close_all, mcap_logger, record_batch, tensorboard, write_summary
from microbot.apps.training.train import (
    TrainingDiverged,
    _finite,
    _history_row,
    raise_if_stopped,
)
from microbot.apps.training.warmup import WARMUP_REPORT_S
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
from microbot.curriculum.randomize import RandomizeConfig
from microbot.errors import ConfigError
from microbot.files import atomic
from microbot.recipes import TrainConfig
from microbot.runs import checkpoint_config, load_checkpoint, load_widened, save_atomic
from microbot.task import build_env

REPLAY_FILE = "replay.pt"
PRIOR_SEED = 7919  # the prior's simulation: seeded apart from the run's own env
# what a transition keeps: the step's observation and action, the next observation, reward and end flags
KEYS = (S.OBS_KEY, S.ACTION_KEY, ("next", S.OBS_KEY), ("next", "reward"), ("next", "done"), ("next", "terminated"),
        ("next", "truncated"))
ENDED = "terminated_at_window_end"
METRICS = ("loss_qvalue", "loss_actor", "loss_anchor", "alpha", "entropy")


class Learner:
    """The networks, loss, optimiser, replay buffer and update of one off-policy run (``cfg.algo``)."""

    def __init__(self, cfg: TrainConfig, device: torch.device):
        op, width = cfg.offpolicy, cfg.env.obs.width
        self.cfg, self.op = cfg, op
        self.actor = make_actor(cfg.ppo, device, width)  # what is saved and deployed
        self.trained = training_actor(self.actor, op, cfg.ppo.hidden, cfg.ppo.log_std_init)  # its mean is actor's
        self.loss = make_loss(cfg.algo, self.trained, make_qvalue(op, cfg.algo, device, width), op)
        self.optim = make_optimizer(cfg.algo, self.loss, op)
        self.anchor: list[tuple[torch.Tensor, torch.Tensor]] = []  # (actor weight, its start): set_anchor
        self.update = make_update(cfg.algo, self.loss, self.optim, op, self.anchor)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(op.buffer_size, device=device))  # sampled by size
        self.n_step = MultiStepTransform(op.n_step, op.gamma) if op.n_step > 1 else None
        self.policy = exploration_policy(cfg.algo, self.trained, op)
        prior = LazyTensorStorage(op.prior_frames, device=device) if op.prior_frames else None
        self.prior = ReplayBuffer(storage=prior) if prior is not None else None  # the starting policy's, in the sim
        self._prior_n_step = MultiStepTransform(op.n_step, op.gamma) if op.n_step > 1 else None

    def state_dict(self) -> dict:
        out = {"actor": self.actor.state_dict(), "learner": self.loss.state_dict(), "optim": self.optim.state_dict()}
        if self.anchor:
            out["anchor"] = [w0 for _, w0 in self.anchor]
        return out

    def set_anchor(self, start: list[torch.Tensor] | None = None) -> None:
        """The actor's weights now (or ``start``, a checkpoint's ``anchor``) as what ``actor_anchor`` holds it to."""
        weights = list(self.loss.actor_network_params.values(True, True))
        starts = start if start is not None else [w.detach().clone() for w in weights]
        self.anchor[:] = list(zip(weights, starts, strict=True))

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

    def add(self, batch, prior: bool = False) -> int:
        """Put a collected batch ``[W, T]`` into the buffer (``prior``: the prior buffer), as n-step transitions if
        ``n_step`` > 1; returns how many transitions went in."""
        data = _transitions(batch, self._prior_n_step if prior else self.n_step)
        if data is None:
            return 0
        (self.prior if prior else self.buffer).extend(data)
        return data.numel()

    def sample(self):
        """One minibatch: ``prior_fraction`` of it from the prior buffer (all of it while the online one is
        empty), the rest from the online buffer (RLPD's symmetric sampling)."""
        n = self.op.batch_size
        if self.prior is None or len(self.prior) == 0:
            return self.buffer.sample(n)
        k = n if len(self.buffer) == 0 else round(n * self.op.prior_fraction)
        parts = [self.prior.sample(k)] if k else []
        if k < n:
            parts.append(self.buffer.sample(n - k))
        return torch.cat(parts) if len(parts) > 1 else parts[0]

    def fill_prior(self, env, report=print, stop=None) -> int:
        """``prior_frames`` transitions of the exploration policy (the starting one) in ``env``; returns how many.
        ``stop()`` true (a signal) ends it after the current batch."""
        op = self.op
        per_batch = env.batch_size.numel() * op.steps_per_batch
        report(f"prior: {op.prior_frames} transitions of the starting policy in the simulation "
               f"({env.batch_size.numel()} worlds; no rig time)")
        collector = Collector(env, self.policy, frames_per_batch=per_batch,
                              total_frames=-(-op.prior_frames // per_batch) * per_batch,
                              auto_register_policy_transforms=False)
        added = 0
        try:
            for batch in collector:
                added += self.add(batch, prior=True)
                if stop is not None and stop():
                    break
        finally:
            collector.shutdown()
        return added

    def pretrain_critic(self, steps: int) -> float:
        """``steps`` critic-only gradient steps on the prior buffer (the actor fixed); the last critic loss."""
        loss = float("nan")
        for k in range(steps):
            loss = self.update(self.prior.sample(self.op.batch_size), k, critic_only=True)["loss_qvalue"]
        return loss

    def learn(self, steps: int, first: int, critic_only: bool = False) -> tuple[dict, bool]:
        """``steps`` gradient steps (numbered from ``first``, for the actor's delay; ``critic_only``: the actor held,
        ``offpolicy.actor_start_frames``): the mean of each metric (NaN where none was computed) and whether every
        loss computed was finite."""
        sums: dict[str, list[float]] = {}
        sample = None
        for k in range(steps):
            sample = self.sample()
            for key, v in self.update(sample, first + k, critic_only).items():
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


def _transitions(batch, n_step: MultiStepTransform | None):
    """A collected batch ``[W, T]`` as flat transitions of ``KEYS`` (n-step ones through ``n_step``; None while the
    transform still holds fewer than n steps of every world)."""
    data = batch.select(*KEYS)
    if n_step is not None:
        # the transform gathers every "next" entry from the window's last step except the end flags; a copy of
        # ``terminated`` under another name is gathered, so a window that ends on an ROI exit is not bootstrapped
        data.set(("next", ENDED), data.get(("next", "terminated")))
        data = n_step.inv(data)
        if data is None:
            return None
        data.set(("next", "terminated"), data.get(("next", ENDED)))
        del data["next", ENDED]
    return data.reshape(-1)


def learn(cfg: TrainConfig, device: torch.device, run: Path, start: dict, progress: bool, origin: dict,
          live: str | None, rig, flag: dict) -> Path:
    """The off-policy training proper (``microbot.apps.training.train.train``'s learner): the same run folder,
    checkpoints, summary and logs as PPO's ``_train``. ``rig`` (a ``microbot.apps.rig_session.RigSession``): the
    transitions come from the rig, one episode per batch, and the coils are off while the learner updates. ``flag``:
    the signals' (``train._stop_on_signals``), which stop the prior, the pretraining and the loop."""
    torch.manual_seed(cfg.seed)
    env = build_env(cfg, device, num_worlds=cfg.env.num_worlds, seed=cfg.seed) if rig is None else rig.stage_env(cfg)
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
    if cfg.offpolicy.actor_anchor:  # the starting weights (a resume: the run's own start, kept in its checkpoint)
        learner.set_anchor(start["resume"].get("anchor") if "resume" in start else None)
    _prior(cfg, learner, device, state, fresh="resume" not in start, report=rig.log if rig else tqdm.write,
           stop=partial(flag.get, "raised"))
    if rig is not None:  # the rig's time carries over a resume; its info is this one's
        state["rig"] = {**state.get("rig", {}), "info": rig.info}
        if rig.before is not None:
            state["rig"]["before"] = rig.before

    def checkpoint(name: str) -> None:
        if not _finite(learner.loss):
            raise TrainingDiverged(f"non-finite weights after {state['frames']} frames: kept the last good "
                                   f"checkpoint in {run / 'checkpoints'}")
        save_atomic({**learner.state_dict(), "state": state, "config": config.to_container(cfg)},
                    run / "checkpoints" / name)

    tb = tensorboard(cfg, run)
    mcap = mcap_logger(cfg, run, env, resume="resume" in start, live=live, rig=rig)
    stopped, fault = 0, None
    closers = [mcap.close if mcap is not None else None, tb.close if tb is not None else None,
               lambda: write_summary(cfg, run, state, device, origin, interrupted=bool(stopped),
                                      live=mcap.live_stats if mcap is not None else None)]
    try:
        flag["signum"] = flag["raised"]  # a signal in the prior or the pretraining: no batch
        try:
            _loop(cfg, env, learner, state, checkpoint, tb, mcap, progress, device, flag, rig)
        except RIG_FAULTS as e:  # coils at 0 A already; the weights are the last complete batch's
            stopped, fault = flag["raised"] or rig.signum or -1, e
        else:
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
    raise_if_stopped(state, run, stopped, fault, rig)
    return run


def _prior(cfg: TrainConfig, learner: Learner, device: torch.device, state: dict, fresh: bool,
           report=tqdm.write, stop=None) -> None:
    """The prior buffer filled in the nominal simulation (``cfg`` without its randomisation: the starting policy's
    own world) and, for a fresh run, the critics pretrained on it (``state["critic_pretrain"]``). A resume refills
    the prior (it is not saved; the same seed) and keeps the critics it saved. ``stop()`` true (a signal) ends
    either after its current batch or step: the pretraining is then ``stopped`` after the steps it took,
    and a resume takes the rest."""
    op = cfg.offpolicy
    if learner.prior is None:
        return
    nominal = replace(cfg, randomize=RandomizeConfig())
    sim = build_env(nominal, device, num_worlds=op.prior_worlds, seed=cfg.seed + PRIOR_SEED)
    learner.fill_prior(sim, report=report, stop=stop)
    was = state.get("critic_pretrain") or {}
    if op.critic_pretrain_steps and (fresh or was.get("stopped")):
        state["critic_pretrain"] = _pretrain(learner, op.critic_pretrain_steps, was, report, stop or (lambda: 0))


def _pretrain(learner: Learner, total: int, was: dict, report, stop) -> dict:
    """Critic-only steps on the prior up to ``total`` (less ``was``'s, taken before a stop), telling how far they
    are every ``WARMUP_REPORT_S`` seconds; a ``stop()`` ends them after the current step (``stopped: true``)."""
    steps, loss, spent = int(was.get("steps", 0)), was.get("loss_qvalue", float("nan")), float(was.get("s", 0.0))
    if stop():  # in the prior's collection: none taken here
        return {"steps": steps, "loss_qvalue": loss, "s": spent, "stopped": True}
    report(f"prior: pretraining the critics, {total - steps} steps (the starting actor held; no rig time)")
    t0 = last = time.perf_counter()
    while steps < total and not stop():
        loss = learner.pretrain_critic(1)
        steps += 1
        now = time.perf_counter()
        if now - last >= WARMUP_REPORT_S and steps < total:
            last = now
            report(f"prior: critics pretraining {steps}/{total} steps ({steps / total:.0%}), loss {loss:.3g}, "
                   f"{now - t0:.0f} s")
    out = {"steps": steps, "loss_qvalue": loss, "s": round(spent + time.perf_counter() - t0, 1)}
    if steps < total:
        return {**out, "stopped": True}
    report(f"prior: critics pretrained, {total} steps, loss {loss:.3g}")
    return out


def _loop(cfg: TrainConfig, env, learner: Learner, state: dict, checkpoint, tb, mcap, progress: bool,
          device: torch.device, flag: dict, rig=None) -> None:
    """Collect-store-learn iterations until ``offpolicy.total_frames`` (or a signal sets ``flag``). On the rig each
    batch starts with a reset (homing) and the coils are off while the learner updates."""
    op = cfg.offpolicy
    per_batch = (cfg.env.num_worlds if rig is None else 1) * op.steps_per_batch
    remaining = max(op.total_frames - state["frames"], 0)
    if remaining == 0 or flag["signum"]:
        return
    if rig is not None:
        rig.mark()  # the rig's time from here on is training's
    collector = Collector(env, learner.policy, frames_per_batch=per_batch,
                          total_frames=-(-remaining // per_batch) * per_batch, device=device, storing_device=device,
                          init_random_frames=max(op.init_random_frames - state["frames"], 0),
                          auto_register_policy_transforms=False, reset_at_each_iter=rig is not None)
    bar = tqdm(total=op.total_frames, initial=state["frames"], unit="frames", unit_scale=True, disable=not progress,
               dynamic_ncols=True)
    t_prev = time.perf_counter()
    try:
        for batch in collector:
            if rig is not None:
                rig.after_batch(state["rig"], batch)  # coils off before learning
            row = _learn_batch(cfg, learner, state, batch, t_prev)
            collector.update_policy_weights_()
            if rig is not None:
                row.update({f"rig_{k}": state["rig"][k] for k in RIG_COUNTERS if k in state["rig"]})
            record_batch(cfg, state, row, batch, tb, mcap, checkpoint)
            bar.update(batch.numel())
            if rig is not None:
                bar.set_postfix(rig.postfix(state["rig"], [h["final_distance_um"] for h in state["history"]]))
            else:
                bar.set_postfix(final_um=f"{row['final_distance_um']:.0f}", grads=state["grad_steps"])
            t_prev = time.perf_counter()
            flag["signum"] = flag["raised"]
            if flag["signum"]:
                break
    finally:
        bar.close()
        collector.shutdown()


def _learn_batch(cfg: TrainConfig, learner: Learner, state: dict, batch, t_prev: float) -> dict:
    """Store ``batch`` and take the gradient steps it earns; the batch's history row."""
    op = cfg.offpolicy
    t_learn = time.perf_counter()
    lr = op.lr * (max(1.0 - state["frames"] / op.total_frames, 0.0) if op.anneal_lr else 1.0)
    set_lr(learner.optim, op, lr / op.lr)
    learner.add(batch)
    state["frames"] += batch.numel()
    steps = _grad_steps(op, state, batch.numel())
    metrics, finite = learner.learn(steps, state["grad_steps"], critic_only=state["frames"] <= op.actor_start_frames)
    state["grad_steps"] += steps
    if not finite:
        raise TrainingDiverged(f"non-finite loss after {state['frames']} frames ({metrics}): kept the last "
                               "good checkpoint (checkpoints/latest.pt)")
    now = time.perf_counter()
    state["batches"] += 1
    state["wall_s"] += now - t_prev
    metrics["grad_steps"] = state["grad_steps"]
    return _history_row(batch, state, lr, t_learn - t_prev, now - t_learn, metrics)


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

