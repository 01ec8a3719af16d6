"""Training (CleanRL-readable): collect with TorchRL's Collector, GAE, ClipPPOLoss epochs, checkpoints, logs.

A run folder (``microbot.runs.dirs``) holds ``config.yaml`` (resolved), ``checkpoints/latest.pt`` and
``checkpoints/final.pt`` (written atomically), TensorBoard scalars in ``tb/``, sampled rollouts in
``rollouts/train*.mcap`` and ``summary.json`` (frames, wall time, frames/s, training history, errors).

Nothing is written before the config, the run folder, ``--resume`` and ``init_from`` are all checked. On SIGTERM or
SIGINT (Ctrl-C, ``timeout``, a scheduler's preemption) the current batch finishes (of the loop, or of a phase before
it: the critic's warm-up, an off-policy prior or pretraining step), a checkpoint, the MCAP index and
``summary.json`` are written, and :class:`Interrupted` is raised; ``--resume`` continues exactly there. A
non-finite loss or weight stops training (:class:`TrainingDiverged`) without overwriting the last good checkpoint.
A run that would not fit in the device's memory is refused before anything is allocated or written
(``microbot.task.memory``). A write that fails (a full disk, a read-only or vanished folder) stops training with one
``WriteError`` that names the file, the cause, the last complete checkpoint kept and the ``--resume`` that continues
from it; every file is written whole or not at all (``microbot.files.atomic``).

Under ``torchrun`` (``microbot.runs.distributed``) each of N ranks simulates ``env.num_worlds / N`` worlds on its own
device with the seed ``seed + rank``, and each minibatch is N shards of ``ppo.minibatch_size / N`` frames, one per
rank: the update averages the ranks' gradients (one all-reduce) and standardises the advantages with the whole
minibatch's statistics, so the global batch and the update equal a one-process run's and every rank holds the same
weights. Rank 0 alone writes the run folder; the ranks agree on a stop signal and stop together.
"""
from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from pathlib import Path

import torch
from torchrl.collectors import Collector
from tqdm import tqdm

from microbot import config
from microbot.apps.rig_session import RIG_COUNTERS, RIG_FAULTS, RigStopped
from microbot.apps.training.records import close_all, mcap_logger, record_batch, tensorboard, write_summary
from microbot.apps.training.start import check_rig, check_start
from microbot.apps.training.warmup import warm_up
from microbot.control.ppo import (
    annealed_lr,
    learn,
    load_optimizer_state,
    make_actor,
    make_critic,
    make_loss,
    make_optimizer,
    make_update,
    set_log_std,
    set_lr,
)
from microbot.errors import ConfigError, Resumable, UserError, WriteError
from microbot.files import atomic
from microbot.live.session import LiveTarget
from microbot.logging import LoggingError
from microbot.recipes import TrainConfig
from microbot.runs import (
    checkpoint_config,
    distributed,
    load_widened,
    prepare_run_dir,
    provenance,
    save_atomic,
    space,
)
from microbot.task import build_env, memory, resolve_device


class Interrupted(Resumable):
    """Training stopped on a signal after writing a checkpoint; ``--resume`` the run folder to continue (``hint``).
    ``on_rig``: it trained on a rig (its coils are at 0 A)."""

    def __init__(self, what: str, signum: int, on_rig: bool = False, hint: str = ""):
        super().__init__(what, hint)
        self.signum, self.on_rig = signum, on_rig


class TrainingDiverged(UserError):
    """A loss or a weight became non-finite; the last good checkpoint was kept."""


def train(cfg: TrainConfig, run: Path | None = None, resume: bool = False, progress: bool = True,
          overwrite: bool = False, origin: dict | None = None,
          on_run_dir: Callable[[Path], None] | None = None, live: LiveTarget | None = None, rig=None,
          learner: Callable[..., Path] | None = None, planned: dict | None = None) -> Path:
    """Train PPO as ``cfg`` says (or ``learner``, ``_train``'s stand-in: ``microbot.apps.training.learners``); returns
    the run
    folder. On CUDA, float32 matmuls use TF32 while it runs
    (``ppo.tf32``); the process's previous setting is restored afterwards. ``origin`` (``recipe``, ``overrides``)
    goes into summary.json's provenance (``microbot.runs.provenance``). ``on_run_dir`` is told the run folder as
    soon as it is made (rank 0), before training starts. ``live`` (``"[HOST:]PORT"``, or a command's
    ``LiveSession``: one server for its logs) serves the sampled worlds' log live (rank 0), its counts in
    summary.json's ``live``. ``rig`` (a ``microbot.apps.rig.train.RigSession``) trains on the rig instead of the sim
    (``cfg.rig.enabled``): see ``microbot.apps.rig.train``. ``planned``: what ``plan_start`` returned for these
    arguments, checked by the caller before it touched the rig."""
    if live is not None and not cfg.log.mcap:
        raise ConfigError("--live serves what the MCAP log writes: it needs log.mcap=true")
    if (learner is None) != (cfg.algo == "ppo"):
        raise ConfigError(f"algo: {cfg.algo} trains through microbot.apps.training.learners.train")
    check_rig(cfg, rig)
    device = distributed.rank_device(resolve_device(cfg.env.device))
    _check_ranks(cfg)
    memory.check_training(cfg, device)  # before anything is allocated or written
    # checkpoints travel from rank 0 to the others as CPU tensors; one process maps them onto its device at once
    where = device if distributed.world_size() == 1 else torch.device("cpu")
    start, run = distributed.on_main(_start, cfg, run, resume, overwrite, where, on_run_dir, planned)
    before = torch.backends.cuda.matmul.allow_tf32
    try:
        if device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = cfg.ppo.tf32
        origin = origin or {"recipe": cfg.name, "overrides": None}
        now = provenance.collect(origin["recipe"], origin["overrides"], device)  # at the start: the code that ran
        # from here every phase (a critic's warm-up, a prior, training) stops on a signal with a checkpoint
        with _stop_on_signals(rig.request_stop if rig is not None else None,
                              initial=rig.signum if rig is not None else 0) as flag:
            done = (learner or _train)(cfg, device, run, start, progress, now, live, rig, flag)
        if flag["raised"]:  # after the last batch, as the finished training closed its files
            raise _stopped_when_finished(run, flag["raised"], rig)
        return done
    except (WriteError, LoggingError) as e:  # a full disk, a read-only or vanished folder: one line, what is kept
        frames = space.latest_frames(run)  # read back once: what is kept decides how to go on
        raise space.as_write_error(e).but(kept=space.kept(run, frames), hint=space.resume_hint(run, frames)) from None
    finally:
        torch.backends.cuda.matmul.allow_tf32 = before


def _stopped_when_finished(run: Path, signum: int, rig=None) -> Interrupted:
    """What a signal says that came once the last batch was trained (as the run closed its files): the finished
    training is kept, and what comes after it (an evaluation) did not start."""
    then = f"evaluate it on the rig with {rig.resume_hint(run)}" if rig is not None else \
        f"evaluate it with microbot eval {run}"
    return Interrupted(f"stopped by {signal.Signals(signum).name} as the finished training closed its files"
                       f"{'; the coils are at 0 A' if rig is not None else ''}; it is kept (checkpoints/final.pt)",
                       signum, on_rig=rig is not None, hint=then)


def _check_ranks(cfg: TrainConfig) -> None:
    """Several ranks split the worlds and each minibatch evenly, or refuse to start."""
    n = distributed.world_size()
    minibatch = min(cfg.ppo.minibatch_size, cfg.env.num_worlds * cfg.ppo.rollout_steps)
    if cfg.env.num_worlds % n:
        raise ConfigError(f"env.num_worlds ({cfg.env.num_worlds}) must be a multiple of the number of ranks ({n})")
    if minibatch % n:
        raise ConfigError(f"ppo.minibatch_size ({minibatch}) must be a multiple of the number of ranks ({n}): each "
                          "rank takes minibatch_size / ranks frames of its own")


def _start(cfg: TrainConfig, run: Path | None, resume: bool, overwrite: bool, device: torch.device, on_run_dir=None,
           planned: dict | None = None):
    """The checks, then the run folder (rank 0 only): ``(start, run)``."""
    start = planned if planned is not None else check_start(cfg, run, resume, device)  # before anything is written
    run = prepare_run_dir(run, cfg.name, resume=resume, overwrite=overwrite)
    if on_run_dir is not None:
        on_run_dir(run)
    if resume:
        space.remove_temporaries(run)  # a killed process's half-written files
    return start, run


@contextmanager
def _stop_on_signals(on_signal: Callable[[int], None] | None = None, initial: int = 0):
    """A flag set by SIGTERM or SIGINT (main thread only), held from the start of training to its end: the phases
    before the loop (the critic's warm-up, an off-policy prior and pretraining) stop after their current batch or
    step (``raised``), the loop after the current batch (``signum``, what the ranks agreed); on the rig,
    ``on_signal(signum)`` stops the rig's loop at once, see ``microbot.apps.rig.train``; ``initial``: a signal that
    came before (the rig session's): no batch is collected.

    The handler writes ``raised`` alone; the loop writes what the ranks agreed in ``signum``. One key for both lost a
    signal that came while the ranks were agreeing (the agreed 0 overwrote it)."""
    flag = {"raised": initial, "signum": initial}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}

    def handler(signum, frame):
        flag["raised"] = signum
        if on_signal is not None:
            on_signal(signum)

    for s in previous:
        signal.signal(s, handler)
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _critic_maps(was, now) -> bool:
    """Whether a critic trained on observation config ``was`` maps onto ``now``'s critic (``load_widened``: its
    input terms all among ``now``'s critic layout, each the same size)."""
    have = dict(now.critic_layout())
    return all(have.get(term) == n for term, n in was.critic_layout())


def _finite(*modules: torch.nn.Module) -> bool:
    return all(bool(torch.isfinite(p).all()) for m in modules for p in m.parameters())


def _train(cfg: TrainConfig, device: torch.device, run: Path, start: dict, progress: bool, origin: dict,
           live: LiveTarget | None, rig, flag: dict) -> Path:
    """The training proper; ``origin`` is the provenance collected at the start, ``flag`` the signals'
    (``_stop_on_signals``)."""
    ranks, main = distributed.world_size(), distributed.is_main()
    seed = distributed.rank_seed(cfg.seed)  # the env's and the sampling's; rank 0 (or one process): cfg.seed
    torch.manual_seed(seed)
    if rig is None:
        env = build_env(cfg, device, num_worlds=cfg.env.num_worlds // ranks, seed=seed)
    else:  # the rig (one world) in the run's stage; a fresh critic is fitted in a simulation of the policy's world
        env = rig.stage_env(cfg)
    if main:
        atomic.write_text(run / "config.yaml", config.to_yaml(cfg))
    obs = cfg.env.obs  # the critic may see more than the actor (``critic_terms``: an asymmetric actor-critic)
    actor = make_actor(cfg.ppo, device, obs.width)
    critic = make_critic(cfg.ppo, device, obs.critic_width, obs.critic_key)
    loss_fn, gae = make_loss(actor, critic, cfg.ppo, normalize_advantage=ranks == 1)  # else: learn, across ranks
    optim = make_optimizer(loss_fn, cfg.ppo, device)
    state = {"frames": 0, "batches": 0, "wall_s": 0.0, "history": [], "log_s": 0.0, "segments": 0}
    if "resume" in start:
        ck = start["resume"]
        actor.load_state_dict(ck["actor"]), critic.load_state_dict(ck["critic"])
        load_optimizer_state(optim, ck["optim"])
        state.update(ck["state"])
    elif "init" in start:
        ck = start["init"]
        was = checkpoint_config(ck, cfg.init_from).env.obs
        load_widened(actor, ck["actor"], was.layout(), obs.layout())
        if cfg.ppo.init_log_std is not None:  # the start's exploration widened (or narrowed) before any data
            set_log_std(actor, cfg.ppo.init_log_std)
        # a zoo policy holds its actor only, and a critic that saw terms this run's lacks cannot be mapped onto it:
        # the critic then starts afresh
        if "critic" in ck and _critic_maps(was, obs):
            load_widened(critic, ck["critic"], was.critic_layout(), obs.critic_layout())
        elif cfg.ppo.critic_warmup_frames and main:  # fitted to the actor first (a sim of its world on the rig)
            state["critic_warmup"] = warm_up(cfg, env, actor, critic, gae, device, seed, flag, rig)
    warm = state.get("critic_warmup") or {}
    if "resume" in start and warm.get("stopped") and main:  # a warm-up a signal stopped goes on where it was
        state["critic_warmup"] = warm_up(cfg, env, actor, critic, gae, device, seed, flag, rig, done=warm)
    if rig is not None:  # the rig's time (periods, homing, episodes) carries over a resume; its info is this one's
        state["rig"] = {**state.get("rig", {}), "info": rig.info}
        if rig.before is not None:
            state["rig"]["before"] = rig.before
    weights = [*actor.parameters(), *critic.parameters()]
    distributed.broadcast_(weights)  # every rank starts from rank 0's weights
    update = make_update(loss_fn, optim, cfg.ppo, device, average_grads=distributed.average_ if ranks > 1 else None)

    def checkpoint(name: str) -> None:
        if not _finite(actor, critic):
            raise TrainingDiverged(f"non-finite weights after {state['frames']} frames: kept the last good "
                                   f"checkpoint in {run / 'checkpoints'}")
        distributed.check_same(weights, "weights")
        if main:
            save_atomic({"actor": actor.state_dict(), "critic": critic.state_dict(), "optim": optim.state_dict(),
                         "state": state, "config": config.to_container(cfg)}, run / "checkpoints" / name)

    tb = tensorboard(cfg, run) if main else None
    mcap = mcap_logger(cfg, run, env, resume="resume" in start, live=live, rig=rig) if main else None
    stopped = 0
    closers = [mcap.close if mcap is not None else None, tb.close if tb is not None else None,
               (lambda: write_summary(cfg, run, state, device, origin, interrupted=bool(stopped),
                                       live=mcap.live_stats if mcap is not None else None)) if main else None]
    try:
        # a signal before the loop (in the warm-up): every rank stops before the first batch
        flag["signum"] = distributed.agree_max(flag["raised"], "agreeing to stop on a signal")
        try:
            _loop(cfg, env, actor, gae, update, optim, state, checkpoint, tb, mcap, progress, device, flag, rig)
        except RIG_FAULTS as e:  # coils at 0 A already; the weights are the last complete batch's
            stopped = flag["raised"] or rig.signum or -1  # a signal (stopped the loop) or a fault
            fault = e
        else:
            stopped, fault = flag["signum"], None
        state["segments"] = mcap.segment_count if mcap is not None else state["segments"]
        checkpoint("latest.pt")
        if not stopped:
            checkpoint("final.pt")
    except BaseException:
        close_all(closers, quiet=True)  # the first failure is the one to tell: a full disk fails these again
        raise
    close_all(closers, quiet=False)
    raise_if_stopped(state, run, stopped, fault, rig)
    return run


def raise_if_stopped(state: dict, run: Path, stopped: int, fault: BaseException | None, rig=None) -> None:
    """A training that a signal (``stopped`` > 0, its number) or a rig fault (``stopped`` < 0, ``fault``) ended
    early raises what says so, with the command that continues it; a finished one (0) returns."""
    if not stopped:
        return
    again = rig.resume_hint(run) if rig is not None else f"microbot train --resume {run}"
    if stopped > 0:
        where = " (in the critic's warm-up)" if (state.get("critic_warmup") or {}).get("stopped") else \
            " (in the critics' pretraining)" if (state.get("critic_pretrain") or {}).get("stopped") else ""
        raise Interrupted(f"stopped by {signal.Signals(stopped).name} after {state['frames']} frames{where}"
                          f"{'; the coils are at 0 A' if rig is not None else ''}", stopped, on_rig=rig is not None,
                          hint=f"continue with {again}")
    raise RigStopped(f"rig stopped ({fault}) with the coils at 0 A after {state['frames']} frames "
                     f"({state['rig'].get('rig_s', 0):.0f} s of rig time); kept the checkpoint of the last "
                     f"complete batch", hint=f"continue with {again}")


def _loop(cfg, env, actor, gae, update, optim, state, checkpoint, tb, mcap, progress, device, flag, rig=None) -> None:
    """Collect-learn iterations until ``ppo.total_frames`` (or a signal sets ``flag``). On the rig each batch starts
    with a reset (homing) and the coils are off while the learner updates."""
    remaining = max(cfg.ppo.total_frames - state["frames"], 0)
    if remaining == 0 or flag["signum"]:  # done, or stopped before the first batch (in the critic's warm-up)
        return
    ranks = distributed.world_size()
    all_sum = distributed.sum_ if ranks > 1 else None
    # several ranks: advantages standardised over the whole minibatch, losses averaged over the ranks
    learn_batch = learn if ranks == 1 else partial(learn, all_sum=all_sum)
    # each rank's share of the worlds and of every minibatch; ceil(ceil(R / N) / f) = ceil(R / (N f)) batches
    ppo = replace(cfg.ppo, minibatch_size=min(cfg.ppo.minibatch_size, cfg.env.num_worlds * cfg.ppo.rollout_steps)
                  // ranks) if ranks > 1 else cfg.ppo
    worlds = cfg.env.num_worlds // ranks if rig is None else 1
    if rig is not None:
        rig.mark()  # the rig's time from here on is training's
    collector = Collector(env, actor, frames_per_batch=worlds * cfg.ppo.rollout_steps,
                          total_frames=-(-remaining // ranks), device=device, storing_device=device,
                          auto_register_policy_transforms=False, reset_at_each_iter=rig is not None)
    bar = tqdm(total=cfg.ppo.total_frames, initial=state["frames"], unit="frames", unit_scale=True,
               disable=not (progress and distributed.is_main()), dynamic_ncols=True)
    t_prev = time.perf_counter()
    try:
        for batch in collector:
            if rig is not None:
                rig.after_batch(state["rig"], batch)  # coils off before learning
            t_learn = time.perf_counter()
            lr = annealed_lr(cfg.ppo, state["frames"])
            set_lr(optim, lr)
            metrics = learn_batch(batch, gae, update, ppo)
            if not all(math.isfinite(metrics[k]) for k in ("loss_objective", "loss_critic")):
                raise TrainingDiverged(f"non-finite loss after {state['frames']} frames ({metrics}): kept the last "
                                       "good checkpoint (checkpoints/latest.pt)")
            collector.update_policy_weights_()
            now = time.perf_counter()
            state["frames"] += batch.numel() * ranks
            state["batches"] += 1
            state["wall_s"] += now - t_prev  # carried over by a resume, so frames/s stays right
            row = _history_row(batch, state, lr, t_learn - t_prev, now - t_learn, metrics, all_sum)
            if rig is not None:
                row.update({f"rig_{k}": state["rig"][k] for k in RIG_COUNTERS if k in state["rig"]})
            record_batch(cfg, state, row, batch, tb, mcap, checkpoint)
            bar.update(batch.numel() * ranks)
            if rig is not None:
                bar.set_postfix(rig.postfix(state["rig"], [h["final_distance_um"] for h in state["history"]]))
            else:
                bar.set_postfix(final_um=f"{row['final_distance_um']:.0f}",
                                fps=f"{state['frames'] / state['wall_s']:.0f}")
            t_prev = time.perf_counter()
            flag["signum"] = distributed.agree_max(flag["raised"], "agreeing to stop on a signal")
            if flag["signum"]:  # every rank stops after the same batch
                break
    finally:
        bar.close()
        collector.shutdown()


def _episode_stats(batch, all_sum=None) -> tuple[float, float, int]:
    """Mean final distance (m) and return of the episodes that ended in this batch (of every rank's, with
    ``all_sum``)."""
    done = batch["next", "done"][..., 0]
    if all_sum is not None:
        d, ret = batch["next", "distance"][..., 0][done], batch["next", "episode_reward"][..., 0][done]
        sums = all_sum(torch.stack([d.double().sum(), ret.double().sum(), done.double().sum()]))
        n = int(sums[2])
        return (float(sums[0] / n), float(sums[1] / n), n) if n else (float("nan"), float("nan"), 0)
    n = int(done.sum())
    if n == 0:
        return float("nan"), float("nan"), 0
    d = batch["next", "distance"][..., 0][done].mean().item()
    ret = batch["next", "episode_reward"][..., 0][done].mean().item()
    return d, ret, n


def _history_row(batch, state: dict, lr: float, collect_s: float, learn_s: float, metrics: dict,
                 all_sum=None) -> dict:
    d, ret, n_ep = _episode_stats(batch, all_sum)
    return {"frames": state["frames"], "wall_s": round(state["wall_s"], 3), "final_distance_um": d * 1e6,
            "episode_return": ret, "episodes": n_ep, "collect_s": round(collect_s, 4), "learn_s": round(learn_s, 4),
            "lr": lr, **metrics}


