"""Evaluation in sim (the paper's figures): deterministic policy on held-out targets.

Writes ``eval.json`` (``final_distance_um_mean``/``_std``, ``n``, the untrained policy's error on the same
targets, time-to-target numbers, heat-map values), every evaluation world's rollout as
``rollouts/eval.mcap``, and PNG figures into the run directory (or --out):
``distance_over_training.png``, ``heatmap_xy.png`` (mean final error over a 10 x 10 grid of xy cells at three
heights, paper Fig. 2e/3c) and ``time_to_target.png`` (distance vs time to a 4 mm target).
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.control.ppo import make_actor
from microbot.curriculum.stage import StageConfig
from microbot.recipes import TrainConfig
from microbot.train import (build_env, checkpoint_config, evaluation_config, load_checkpoint, observation_size,
                            resolve_device)


def _rollout(cfg: TrainConfig, actor, stage: StageConfig, n: int, steps: int, seed: int, device,
             targets: torch.Tensor | None = None):
    """Run ``n`` deterministic episodes of ``steps`` steps; returns the rollout (n, steps) without resets."""
    env = build_env(evaluation_config(cfg, stage), device, num_worlds=n, seed=seed)
    torch.manual_seed(seed)
    td = env.reset()
    if targets is not None:  # fixed target set (heat map): overwrite what the sampler drew
        from microbot.curriculum._target import write_targets

        write_targets(td, env.base_env.roi, None, targets.to(device))
        _refresh_target_error(env, td)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(steps, actor, tensordict=td, auto_reset=False, break_when_any_done=False)


def _refresh_target_error(env, td) -> None:
    """After targets were written from outside the env, recompute the TargetError block (the env's last transform
    when ``env.obs_target_error`` is on) from the new observation."""
    from microbot.curriculum.observations import TargetError

    last = env.transform[-1] if len(env.transform) else None
    if isinstance(last, TargetError):
        obs = td.get("observation")
        td.set("observation", torch.cat([obs[..., :-3], last.error(obs)], -1))


def _eval_stage(cfg: TrainConfig) -> StageConfig:
    e = cfg.eval
    return StageConfig(max_steps=e.steps, target=e.target, target_distance=e.distance, reward="dense",
                       terminate_on_exit=False)


def final_distances(cfg: TrainConfig, actor, device, mcap: Path | None = None) -> torch.Tensor:
    """Final distances (m) of ``eval.n`` deterministic episodes; with ``mcap`` every world's rollout is logged."""
    r = _rollout(cfg, actor, _eval_stage(cfg), cfg.eval.n, cfg.eval.steps, cfg.eval.seed, device)
    if mcap is not None and cfg.log.mcap:
        from microbot.logging import RolloutLogger

        with RolloutLogger(mcap, mode="eval", control_period_s=cfg.env.control_period, i_max=cfg.env.i_max,
                           required=cfg.log.required, overwrite=True) as log:
            log.log(r)
    return r["next", "distance"][:, -1, 0]


def heatmap(cfg: TrainConfig, actor, device, heights=(-0.0025, 0.0, 0.0025)) -> torch.Tensor:
    """Mean final error (m) for targets at the centres of a 10 x 10 xy grid over the ROI, per height: (3, 10, 10)."""
    from microbot.spec import ROI

    roi = ROI()
    lo, hi = roi.low(), roi.high()
    xs = lo[0] + (torch.arange(10) + 0.5) * (hi[0] - lo[0]) / 10
    ys = lo[1] + (torch.arange(10) + 0.5) * (hi[1] - lo[1]) / 10
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    out = []
    stage = replace(_eval_stage(cfg), target="uniform", max_steps=cfg.eval.heatmap_steps)
    for k, z in enumerate(heights):
        t = torch.stack([gx.reshape(-1), gy.reshape(-1), torch.full((100,), z)], -1)
        r = _rollout(cfg, actor, stage, 100, cfg.eval.heatmap_steps, cfg.eval.seed + 1 + k, device, targets=t)
        out.append(r["next", "distance"][:, -1, 0].reshape(10, 10).cpu())
    return torch.stack(out)


def time_to_target(cfg: TrainConfig, actor, device, distance: float = 4e-3, steps: int = 60) -> dict:
    stage = replace(_eval_stage(cfg), target="fixed_distance", target_distance=distance, max_steps=steps)
    r = _rollout(cfg, actor, stage, cfg.eval.n, steps, cfg.eval.seed + 7, device)
    d = r["next", "distance"][..., 0].cpu()  # (n, steps)
    dt = cfg.env.control_period
    t = (torch.arange(steps) + 1) * dt

    def first_below(thr: float) -> torch.Tensor:
        hit = d < thr
        idx = torch.where(hit.any(1), hit.float().argmax(1), torch.full((d.shape[0],), -1))
        return torch.where(idx >= 0, t[idx.clamp_min(0)], torch.full_like(idx, float("nan"), dtype=torch.float32))

    rise = first_below(0.1 * distance)
    reach = first_below(cfg.eval.reach_radius)
    return {"curve_mean_um": (d.mean(0) * 1e6).tolist(), "curve_std_um": (d.std(0) * 1e6).tolist(),
            "t_s": t.tolist(), "rise_time_s_mean": float(rise.nanmean()), "rise_fraction": float((~rise.isnan()).float().mean()),
            "reach_time_s_mean": float(reach.nanmean()), "reach_fraction": float((~reach.isnan()).float().mean())}


def _figures(out: Path, history: list, heat: torch.Tensor | None, ttt: dict, untrained_um: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if history:
        fig, ax = plt.subplots(figsize=(5, 3.2))
        f = [h["frames"] for h in history]
        ax.plot(f, [h["final_distance_um"] for h in history], label="training episodes (stochastic)")
        ax.axhline(untrained_um, color="grey", ls="--", label="untrained (eval targets)")
        ax.set_xlabel("frames"), ax.set_ylabel("final distance (µm)"), ax.set_yscale("log"), ax.legend()
        fig.tight_layout(), fig.savefig(out / "distance_over_training.png", dpi=120), plt.close(fig)
    if heat is not None:
        fig, axes = plt.subplots(1, heat.shape[0], figsize=(4.2 * heat.shape[0], 3.6), constrained_layout=True)
        vmax = float(heat.max() * 1e6)
        for k, ax in enumerate(axes):
            im = ax.imshow(heat[k].T * 1e6, origin="lower", extent=(-10, 10, -10, 10), vmin=0, vmax=vmax, cmap="viridis")
            ax.set_title(f"z = {(-2.5, 0, 2.5)[k]} mm"), ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)")
        fig.colorbar(im, ax=axes, label="final error (µm)")
        fig.savefig(out / "heatmap_xy.png", dpi=120), plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    m, s = torch.tensor(ttt["curve_mean_um"]), torch.tensor(ttt["curve_std_um"])
    ax.plot(ttt["t_s"], m), ax.fill_between(ttt["t_s"], (m - s).clamp_min(1), m + s, alpha=0.3)
    ax.set_xlabel("time (s)"), ax.set_ylabel("distance to target (µm)"), ax.set_yscale("log")
    ax.set_title("4 mm target"), fig.tight_layout(), fig.savefig(out / "time_to_target.png", dpi=120), plt.close(fig)


def evaluate(run_or_checkpoint: str | Path, cfg: TrainConfig | None = None, out: Path | None = None,
             device: str | None = None, figures: bool = True) -> dict:
    """Evaluate a run directory or checkpoint; writes eval.json (+ figures) and returns its content."""
    ck = load_checkpoint(run_or_checkpoint)
    if cfg is None:
        cfg = checkpoint_config(ck)
    dev = resolve_device(device or cfg.env.device)
    src = Path(run_or_checkpoint)
    out = out or (src if src.is_dir() else src.parent.parent)
    out.mkdir(parents=True, exist_ok=True)
    actor = make_actor(cfg.ppo, dev, in_features=observation_size(cfg))
    torch.manual_seed(cfg.seed)
    untrained = make_actor(cfg.ppo, dev, in_features=observation_size(cfg))
    actor.load_state_dict(ck["actor"])
    d = final_distances(cfg, actor, dev, mcap=out / "rollouts" / "eval.mcap")
    d0 = final_distances(cfg, untrained, dev)
    ttt = time_to_target(cfg, actor, dev)
    heat = heatmap(cfg, actor, dev) if cfg.eval.heatmap else None
    result = {
        "n": int(d.numel()), "target": cfg.eval.target, "steps": cfg.eval.steps, "distance_m": cfg.eval.distance,
        "final_distance_um_mean": float(d.mean() * 1e6), "final_distance_um_std": float(d.std() * 1e6),
        "final_distance_um_median": float(d.median() * 1e6),
        "untrained_final_distance_um_mean": float(d0.mean() * 1e6),
        "improvement_factor": float(d0.mean() / d.mean()),
        "time_to_target": ttt, "obs_noise_std_m": cfg.env.obs_noise_std, "obs_quantum_m": cfg.env.obs_quantum,
        "heatmap_um_mean": float(heat.mean() * 1e6) if heat is not None else None,
        "heatmap_um": (heat * 1e6).tolist() if heat is not None else None,
    }
    (out / "eval.json").write_text(json.dumps(result, indent=1))
    history = ck["state"].get("history", [])
    if figures:
        _figures(out, history, heat, ttt, result["untrained_final_distance_um_mean"])
    summary = out / "summary.json"
    if summary.is_file():
        s = json.loads(summary.read_text())
        s.update({k: result[k] for k in ("final_distance_um_mean", "final_distance_um_std", "n",
                                         "untrained_final_distance_um_mean", "improvement_factor")})
        summary.write_text(json.dumps(s, indent=1))
    return result


# --- the `microbot eval` command -------------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("run", help="a run directory (logs/<run>) or a checkpoint .pt")
    parser.add_argument("overrides", nargs="*", help="dotted overrides of the run's config, e.g. eval.n=500")
    parser.add_argument("--out", help="write eval.json and figures here (default: the run directory)")
    parser.add_argument("--device", help="cpu | cuda (default: the run's)")
    parser.add_argument("--no-figures", action="store_true")


def run(args) -> int:
    from omegaconf import OmegaConf

    from microbot.recipes import RecipeError, _merge, _validate

    try:
        ck = load_checkpoint(args.run)
    except FileNotFoundError as e:
        print(f"microbot eval: {e}")
        return 2
    try:
        cfg = _merge(OmegaConf.structured(TrainConfig), ck["config"], str(args.run))
        if args.overrides:
            cfg = _merge(cfg, OmegaConf.from_dotlist(list(args.overrides)), "command line")
        cfg = _validate(cfg, TrainConfig, "command line")
    except RecipeError as e:
        print(f"microbot eval: {e}")
        return 2
    result = evaluate(args.run, cfg=cfg, out=Path(args.out) if args.out else None, device=args.device,
                      figures=not args.no_figures)
    print(json.dumps({k: v for k, v in result.items() if not k.startswith("heatmap_um") and k != "time_to_target"}, indent=1))
    return 0
