"""The PPO training loop (CleanRL-readable): collect with TorchRL's Collector, GAE, ClipPPOLoss epochs.

A run directory ``logs/<run>/`` holds ``config.yaml`` (resolved), ``checkpoints/latest.pt`` and
``checkpoints/final.pt`` (written atomically), TensorBoard scalars in ``tb/``, sampled rollouts in
``rollouts/train*.mcap`` and ``summary.json`` (frames, time, frames/s, training history, errors).
"""
from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import asdict, replace
from pathlib import Path

import torch
from omegaconf import OmegaConf

from microbot.control.ppo import (LEARN_KEYS, annealed_lr, load_optimizer_state, make_actor, make_critic, make_loss,
                                  make_optimizer, make_update, set_lr)
from microbot.curriculum.stage import StageConfig, make_stage
from microbot.envs import SimEAS, SimEASConfig
from microbot.recipes import TrainConfig, to_yaml
from microbot.spec import I_MAX_DEFAULT

LOGS_DIR = Path(os.environ.get("MICROBOT_LOGS", Path(__file__).resolve().parents[1] / "logs"))


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"env.device={name!r} but torch sees no CUDA device")
    return torch.device(name)


def build_env(cfg: TrainConfig, device: torch.device, num_worlds: int | None = None, seed: int | None = None):
    from microbot.spec import ROI

    e = cfg.env
    sim_cfg = SimEASConfig(field_model=e.field_model, i_max=e.i_max, control_period=e.control_period,
                           physics_dt=e.physics_dt, start=e.start, obs_noise_std=e.obs_noise_std,
                           obs_quantum=e.obs_quantum, floor_z=e.floor_z, scene=e.scene, friction=e.friction,
                           max_latency=e.max_latency, flow=e.flow if e.flow.mean_velocity != 0 else None,
                           wall_contacts=e.wall_contacts)
    if not e.wall_contacts:
        check_wall_contacts_off(cfg)
    roi = ROI(**{k: tuple(v) for k, v in (("size", e.roi_size), ("centre", e.roi_centre)) if v is not None})
    seed = cfg.seed if seed is None else seed
    base = SimEAS(num_worlds or e.num_worlds, device=device, config=sim_cfg, seed=seed, roi=roi)
    env = make_stage(base, cfg.stage)
    if cfg.randomize.active:
        from microbot.randomize import DomainRandomization

        env.insert_transform(0, DomainRandomization(cfg.randomize, seed=seed))
    if e.obs_extension != "none":
        from microbot.curriculum.observations import PositionHistory

        env.append_transform(PositionHistory(k=e.obs_history, mode=e.obs_extension, velocity_scale=e.obs_velocity_scale))
    if e.obs_target_error:
        from microbot.curriculum.observations import TargetError

        env.append_transform(TargetError(scale=e.obs_error_scale))
    return env


def check_wall_contacts_off(cfg: TrainConfig) -> None:
    """``env.wall_contacts=false`` is safe only where tests/test_wall_contacts.py bounds it: episodes end on ROI exit,
    and the workspace scene, ROI, field model, current bound, control period and MR are the tested ones (no flow, no
    randomisation), so that one control step cannot carry the MR from inside the ROI to a wall."""
    e, problems = cfg.env, []
    if not cfg.stage.terminate_on_exit:
        problems.append("stage.terminate_on_exit=true")
    if e.scene != "workspace" or e.roi_size is not None or e.roi_centre is not None:
        problems.append("env.scene=workspace with the default ROI")
    if e.field_model != "paper" or e.i_max > I_MAX_DEFAULT or e.control_period > 0.05 + 1e-9:
        problems.append(f"env.field_model=paper, env.i_max <= {I_MAX_DEFAULT} A, env.control_period <= 0.05 s")
    if e.flow.mean_velocity != 0 or cfg.randomize.active:
        problems.append("no flow and no randomize")
    if problems:
        raise ValueError(f"env.wall_contacts=false needs {'; '.join(problems)}: otherwise the MR could reach the "
                         "walls within a step, which would then not stop it (tests/test_wall_contacts.py)")


def evaluation_config(cfg: TrainConfig, stage: StageConfig) -> TrainConfig:
    """``cfg`` for evaluating on ``stage``: always the full scene (``env.wall_contacts`` on)."""
    return replace(cfg, stage=stage, env=replace(cfg.env, wall_contacts=True))


def observation_layout(cfg: TrainConfig) -> list[tuple[str, int]]:
    """The policy observation's blocks for ``cfg``, in order, as (name, floats): the 6-float microbot observation,
    then ``env.obs_extension`` (velocity or history), then ``env.obs_target_error`` (as ``build_env`` appends them)."""
    e = cfg.env
    blocks = [("microbot", 6)]
    if e.obs_extension == "velocity":
        blocks.append(("velocity", 3))
    elif e.obs_extension == "history":
        blocks.append((f"history{e.obs_history}", 3 * (e.obs_history - 1)))
    if e.obs_target_error:
        blocks.append(("target_error", 3))
    return blocks


def observation_size(cfg: TrainConfig) -> int:
    """Floats in the policy's observation for ``cfg`` (6, more with ``env.obs_extension`` and
    ``env.obs_target_error``), without building an env."""
    return sum(n for _, n in observation_layout(cfg))


def checkpoint_config(ck: dict) -> TrainConfig:
    """The TrainConfig a checkpoint was trained with (keys added since then take their defaults)."""
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConfig), ck["config"]))


def make_policy(cfg: TrainConfig, env, device):
    """The actor for ``env``: its input size follows the env's observation spec."""
    return make_actor(cfg.ppo, device, in_features=env.observation_spec["observation"].shape[-1])


def _input_columns(src: list[tuple[str, int]], dst: list[tuple[str, int]]) -> list[int | None]:
    """For each input of layout ``dst``, its column in layout ``src`` (None: a block the source lacks)."""
    start, offset = {}, 0
    for name, n in src:
        start[name], offset = (offset, n), offset + n
    missing = [name for name, _ in src if name not in dict(dst)]
    if missing:
        raise ValueError(f"init_from: the checkpoint's observation has {', '.join(missing)}, which this run's lacks "
                         "(a policy cannot drop inputs it was trained on)")
    cols: list[int | None] = []
    for name, n in dst:
        if name in start and start[name][1] != n:
            raise ValueError(f"init_from: observation block {name!r} has {start[name][1]} floats in the checkpoint, "
                             f"{n} here")
        cols += [start[name][0] + i for i in range(n)] if name in start else [None] * n
    return cols


def load_widened(module: torch.nn.Module, state: dict, src: list[tuple[str, int]],
                 dst: list[tuple[str, int]]) -> None:
    """``load_state_dict``, except that the first layer of a checkpoint trained on a smaller observation (layout
    ``src``, see ``observation_layout``) is widened to this net's (layout ``dst``): each input block keeps its
    weights, blocks the checkpoint lacks get zero columns, so the widened net computes exactly what the checkpoint's
    did."""
    own = module.state_dict()
    fixed = dict(state)
    first = next((k for k, v in state.items() if v.ndim == 2), None)  # the first Linear's weight: (out, inputs)
    if first is not None and first in own:
        value, width = state[first], own[first].shape[1]
        if sum(n for _, n in src) != value.shape[1] or sum(n for _, n in dst) != width:
            raise ValueError(f"init_from: observation layouts {src} -> {dst} do not match the first layer's "
                             f"{value.shape[1]} -> {width} inputs")
        if src != dst:
            cols = _input_columns(src, dst)
            wide = value.new_zeros(value.shape[0], len(cols))
            for j, c in enumerate(cols):
                if c is not None:
                    wide[:, j] = value[:, c]
            fixed[first] = wide
    module.load_state_dict(fixed)


def save_atomic(obj, path: Path) -> None:
    """torch.save to a temporary file, then rename: a crash never leaves a half-written checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_checkpoint(path_or_run: str | Path, map_location="cpu") -> dict:
    p = Path(path_or_run)
    if p.is_dir():
        for name in ("final.pt", "latest.pt"):
            if (p / "checkpoints" / name).is_file():
                p = p / "checkpoints" / name
                break
        else:
            raise FileNotFoundError(f"{path_or_run}: no checkpoints/final.pt or checkpoints/latest.pt in this run")
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint not found: {p}")
    return torch.load(p, map_location=map_location, weights_only=False)


def new_run_dir(name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run = LOGS_DIR / f"{name}-{stamp}"
    k = 1
    while run.exists():
        run = LOGS_DIR / f"{name}-{stamp}-{k}"
        k += 1
    run.mkdir(parents=True)
    return run


def _mcap_logger(cfg: TrainConfig, run: Path, env):
    if not cfg.log.mcap:
        return None
    from microbot.logging import LoggingError, RolloutLogger

    base = env.base_env
    try:
        return RolloutLogger(run / "rollouts" / "train.mcap", mode="train", worlds=cfg.log.mcap_worlds,
                             control_period_s=cfg.env.control_period, roi=base.roi, floor_z=base.cfg.floor_z,
                             coil_poses=base.field_model.coil_poses(), i_max=cfg.env.i_max,
                             required=cfg.log.required, overwrite=True)
    except LoggingError:
        if cfg.log.required:
            raise
        warnings.warn(f"MCAP logging disabled: cannot write under {run / 'rollouts'}", stacklevel=2)
        return None


def _episode_stats(batch) -> tuple[float, float, int]:
    """Mean final distance (m) and return of the episodes that ended in this batch."""
    done = batch["next", "done"][..., 0]
    n = int(done.sum())
    if n == 0:
        return float("nan"), float("nan"), 0
    d = batch["next", "distance"][..., 0][done].mean().item()
    ret = batch["next", "episode_reward"][..., 0][done].mean().item()
    return d, ret, n


def train(cfg: TrainConfig, run: Path | None = None, resume: bool = False, progress: bool = True) -> Path:
    """Train PPO as ``cfg`` says; returns the run directory. On CUDA, float32 matmuls use TF32 while it runs
    (``ppo.tf32``); the process's previous setting is restored afterwards."""
    device = resolve_device(cfg.env.device)
    before = torch.backends.cuda.matmul.allow_tf32
    try:
        if device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = cfg.ppo.tf32
        return _train(cfg, device, run, resume, progress)
    finally:
        torch.backends.cuda.matmul.allow_tf32 = before


def _resume_checkpoint(run: Path, cfg: TrainConfig, device: torch.device) -> dict:
    """The run's latest checkpoint, if its policy observation matches ``cfg``'s (else a ValueError)."""
    ck = load_checkpoint(run, map_location=device)
    was, now = observation_layout(checkpoint_config(ck)), observation_layout(cfg)
    if was != now:
        raise ValueError(f"--resume {run}: the run's policy observation is {was}, this recipe's is {now} "
                         "(check env.obs_extension and env.obs_target_error)")
    return ck


def _train(cfg: TrainConfig, device: torch.device, run: Path | None, resume: bool, progress: bool) -> Path:
    from torchrl.collectors import Collector

    torch.manual_seed(cfg.seed)
    run = run or new_run_dir(cfg.name)
    ck = _resume_checkpoint(run, cfg, device) if resume else None  # checked before anything is written
    env = build_env(cfg, device)  # may refuse the config: also before anything is written
    (run / "config.yaml").write_text(to_yaml(cfg))
    n_obs = env.observation_spec["observation"].shape[-1]
    actor, critic = make_actor(cfg.ppo, device, n_obs), make_critic(cfg.ppo, device, n_obs)
    loss_fn, gae = make_loss(actor, critic, cfg.ppo)
    optim = make_optimizer(loss_fn, cfg.ppo, device)
    state = {"frames": 0, "batches": 0, "wall_s": 0.0, "history": []}
    if ck is not None:
        actor.load_state_dict(ck["actor"]), critic.load_state_dict(ck["critic"])
        load_optimizer_state(optim, ck["optim"])
        state = ck["state"]
    elif cfg.init_from:
        ck = load_checkpoint(cfg.init_from, map_location=device)
        src, dst = observation_layout(checkpoint_config(ck)), observation_layout(cfg)
        load_widened(actor, ck["actor"], src, dst), load_widened(critic, ck["critic"], src, dst)
    W = cfg.env.num_worlds
    frames_per_batch = W * cfg.ppo.rollout_steps
    remaining = max(cfg.ppo.total_frames - state["frames"], 0)
    tb = _tensorboard(cfg, run)
    mcap = _mcap_logger(cfg, run, env)
    update = make_update(loss_fn, optim, cfg.ppo, device)

    def checkpoint(name: str) -> None:
        save_atomic({"actor": actor.state_dict(), "critic": critic.state_dict(), "optim": optim.state_dict(),
                     "state": state, "config": OmegaConf.to_container(OmegaConf.structured(cfg))},
                    run / "checkpoints" / name)

    bar = _progress(cfg.ppo.total_frames, state["frames"], progress)
    if remaining > 0:
        collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=remaining,
                              device=device, storing_device=device,
                              auto_register_policy_transforms=False)
        t_start = time.perf_counter()
        t_prev = time.perf_counter()
        for batch in collector:
            t_learn = time.perf_counter()
            collect_s = t_learn - t_prev
            lr = annealed_lr(cfg.ppo, state["frames"])
            set_lr(optim, lr)
            metrics = learn(batch, gae, update, cfg.ppo)
            learn_s = time.perf_counter() - t_learn
            collector.update_policy_weights_()
            state["frames"] += batch.numel()
            state["batches"] += 1
            wall = state["wall_s"] + time.perf_counter() - t_start
            d, ret, n_ep = _episode_stats(batch)
            row = {"frames": state["frames"], "wall_s": round(wall, 3), "final_distance_um": d * 1e6,
                   "episode_return": ret, "episodes": n_ep, "collect_s": round(collect_s, 4),
                   "learn_s": round(learn_s, 4), "lr": lr, **metrics}
            state["history"].append(row)
            if tb is not None:
                for k, v in row.items():
                    if k != "frames" and v == v:  # skip NaN
                        tb.add_scalar(f"train/{k}", v, state["frames"])
            if mcap is not None and state["batches"] % cfg.log.mcap_every == 1 % cfg.log.mcap_every:
                t_log = time.perf_counter()
                mcap.log(batch)
                state["log_s"] = state.get("log_s", 0.0) + time.perf_counter() - t_log
            if state["batches"] % cfg.log.checkpoint_every == 0:
                checkpoint("latest.pt")
            bar.update(batch.numel())
            bar.set_postfix(final_um=f"{d * 1e6:.0f}", fps=f"{state['frames'] / max(wall, 1e-9):.0f}")
            t_prev = time.perf_counter()
        state["wall_s"] += time.perf_counter() - t_start
        collector.shutdown()
    bar.close()
    checkpoint("latest.pt")
    checkpoint("final.pt")
    if mcap is not None:
        mcap.close()
    if tb is not None:
        tb.close()
    _write_summary(cfg, run, state, device)
    return run


def learn(batch, gae, update, p) -> dict:
    """GAE over the batch, then ``p.epochs`` passes of shuffled minibatches of ``p.minibatch_size`` frames.

    Only the keys the loss reads are gathered per minibatch (``LEARN_KEYS``), and every minibatch has the same
    size (the remainder of each shuffle is left for the next epoch's), so a CUDA-graph ``update`` can replay it.
    """
    with torch.no_grad():
        gae(batch)
    flat = batch.select(*LEARN_KEYS).reshape(-1)
    n = flat.shape[0]
    mb = min(p.minibatch_size, n)
    objective = critic = 0.0
    count = 0
    for _ in range(p.epochs):
        perm = torch.randperm(n, device=flat.device)
        for start in range(0, n - mb + 1, mb):
            lo, lc = update(flat[perm[start : start + mb]])
            objective, critic = objective + lo, critic + lc
            count += 1
    out = {"loss_objective": float(objective / count), "loss_critic": float(critic / count)}
    out["action_std"] = float(batch["scale"].mean()) if "scale" in batch.keys() else float("nan")
    return out


def _tensorboard(cfg: TrainConfig, run: Path):
    if not cfg.log.tensorboard:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        warnings.warn("tensorboard is not installed: no TensorBoard scalars", stacklevel=2)
        return None
    return SummaryWriter(str(run / "tb"))


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="frames", unit_scale=True, disable=not enabled, dynamic_ncols=True)


def _write_summary(cfg: TrainConfig, run: Path, state: dict, device: torch.device) -> None:
    hist = state["history"]
    valid = [h["final_distance_um"] for h in hist if h["final_distance_um"] == h["final_distance_um"]]
    summary = {
        "name": cfg.name, "run": str(run), "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "frames": state["frames"], "wall_s": state["wall_s"],
        "frames_per_s": state["frames"] / state["wall_s"] if state["wall_s"] > 0 else None,
        "mcap_log_s": state.get("log_s", 0.0),  # training-loop time spent in RolloutLogger.log (main thread)
        "train_final_distance_um_first": valid[0] if valid else None,
        "train_final_distance_um_last": valid[-1] if valid else None,
        "stage": asdict(cfg.stage), "num_worlds": cfg.env.num_worlds, "history": hist,
    }
    path = run / "summary.json"
    if path.is_file():  # keep what evaluation added
        old = json.loads(path.read_text())
        summary = {**old, **summary}
    path.write_text(json.dumps(summary, indent=1))


def train_chain(chain, run: Path | None = None, resume: bool = False, progress: bool = True) -> list[Path]:
    """Train a chain's stages in order, each starting from the previous stage's final checkpoint."""
    from microbot.recipes import stage_configs

    run = run or new_run_dir(chain.name)
    runs, previous = [], None
    for k, cfg in enumerate(stage_configs(chain)):
        stage_dir = run / f"{k + 1}-{cfg.name}"
        done = (stage_dir / "checkpoints" / "final.pt").is_file()
        if previous is not None:
            cfg = replace(cfg, init_from=str(previous / "checkpoints" / "final.pt"))
        if not (resume and done):
            stage_dir.mkdir(parents=True, exist_ok=True)
            has_ckpt = (stage_dir / "checkpoints" / "latest.pt").is_file()
            train(cfg, run=stage_dir, resume=resume and has_ckpt, progress=progress)
        runs.append(stage_dir)
        previous = stage_dir
    return runs


# --- the `microbot train` command ------------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("recipe", help="recipe name in recipes/ (e.g. quickstart) or a path to a .yaml")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. ppo.lr=1e-3 env.num_worlds=64")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue this run (its checkpoints/latest.pt)")
    parser.add_argument("--run-dir", help="write the run here instead of logs/<name>-<time>/")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation after training")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from microbot.recipes import ChainConfig, RecipeError, load_recipe

    try:
        cfg = load_recipe(args.recipe, args.overrides)
    except RecipeError as e:
        print(f"microbot train: {e}")
        return 2
    target = Path(args.resume) if args.resume else (Path(args.run_dir) if args.run_dir else None)
    if args.resume and not target.is_dir():
        print(f"microbot train: --resume {args.resume}: no such run directory")
        return 2
    if target is not None:
        target.mkdir(parents=True, exist_ok=True)
    if isinstance(cfg, ChainConfig):
        runs = train_chain(cfg, run=target, resume=bool(args.resume), progress=not args.quiet)
        last, last_cfg = runs[-1], None
    else:
        last = train(cfg, run=target, resume=bool(args.resume), progress=not args.quiet)
        last_cfg = cfg
    if not args.no_eval and (last_cfg is None or last_cfg.eval.after_train):
        from microbot.evaluate import evaluate

        result = evaluate(last)
        print(f"eval: final distance {result['final_distance_um_mean']:.0f} ± {result['final_distance_um_std']:.0f} µm "
              f"(n={result['n']}); untrained {result['untrained_final_distance_um_mean']:.0f} µm")
    print(f"run: {last}")
    return 0
