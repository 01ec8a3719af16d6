"""Evaluation in sim (the paper's figures): the deterministic policy on held-out targets.

Writes ``eval.json`` (``final_distance_um_mean``/``_std``/``_median``, ``n``, the untrained policy's error on the
same targets, time-to-target numbers, heat-map values; strict JSON; every key in RESULTS.md), every evaluation
world's rollout as ``rollouts/eval.mcap``, and PNG figures into a new evaluation folder (or ``out``; the training's
own evaluation into the run folder): ``distance_over_training.png`` (a rig run's headlines its error on the rig,
``rig_eval.json``), ``heatmap_xy.png`` (mean final error over a
10 x 10 grid of xy cells at three heights, paper Fig. 2e/3c) and ``time_to_target.png`` (distance vs time to a 4 mm
target).

Under ``torchrun`` every rank runs its share of each set of episodes (``microbot.runs.distributed.share``) with its
own seed (``eval.seed + 10007 * rank``; rank 0 keeps a single process's), and the results are gathered, so the
figures cover all ``eval.n`` episodes; rank 0 alone writes. The targets then differ from a one-process evaluation's
(the same distribution, other draws).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot import spec as S
from microbot.apps import plots, results
from microbot.control import make_actor
from microbot.curriculum import FixedTargets, StageConfig
from microbot.files.jsonio import read_json, write_json
from microbot.live.session import LiveTarget
from microbot.recipes import TrainConfig
from microbot.recording import RolloutLogger
from microbot.runs import actor_from, checkpoint_config, distributed, load_checkpoint, output_dir, source_label, space
from microbot.task import build_env, eval_stage, evaluation_config, memory, resolve_device

HEIGHTS = (-0.0025, 0.0, 0.0025)  # m, the heat map's three planes
OUTPUTS = ("eval.json", "rollouts", "heatmap_xy.png", "time_to_target.png", "distance_over_training.png")
SEED_STRIDE = 10007  # rank r evaluates with seed + SEED_STRIDE * r
TTT_STEPS = 60  # steps of the time-to-target episodes


def rollout(cfg: TrainConfig, actor, stage: StageConfig, n: int, steps: int, seed: int, device,
            targets: torch.Tensor | None = None, on_step=None):
    """``n`` deterministic episodes of ``steps`` steps in the full scene; ``targets`` (n, 3) m replaces the stage's
    sampler (a heat map's grid). Returns the rollout (n, steps), no resets; ``on_step(td)`` sees every step's
    tensordict as it happens."""
    target = FixedTargets(targets.to(device)) if targets is not None else None
    env = build_env(evaluation_config(cfg, stage), device, num_worlds=n, seed=seed, target=target)
    torch.manual_seed(seed)
    callback = (lambda _env, td: on_step(td)) if on_step is not None else None
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        r = env.rollout(steps, actor, auto_reset=True, break_when_any_done=False, callback=callback)
    if on_step is not None:
        on_step(r[:, -1])  # TorchRL's rollout calls back on every step but the last
    return r


def _eval_logger(cfg: TrainConfig, mcap: Path, live: LiveTarget | None) -> RolloutLogger:
    return RolloutLogger(mcap, mode="eval", control_period_s=cfg.env.control_period, i_max=cfg.env.i_max,
                         roi=cfg.env.roi, required=cfg.log.required, overwrite=True, live=live)


def final_distances(cfg: TrainConfig, actor, device, mcap: Path | None = None, live: LiveTarget | None = None,
                    stats: dict | None = None) -> torch.Tensor:
    """Final distances (m) of ``eval.n`` deterministic episodes; with ``mcap`` every world's rollout is logged,
    in one process step by step as it runs (``live``, ``"[HOST:]PORT"``: also served live; its counts go into
    ``stats["live"]``)."""
    if mcap is not None and cfg.log.mcap and live is not None and distributed.world_size() == 1:
        with _eval_logger(cfg, mcap, live) as log:
            r = rollout(cfg, actor, eval_stage(cfg), cfg.eval.n, cfg.eval.steps, cfg.eval.seed, device,
                        on_step=log.log)
        if stats is not None:
            stats["live"] = log.live_stats
        return r["next", "distance"][:, -1, 0]
    r = spread_rollout(cfg, actor, eval_stage(cfg), cfg.eval.n, cfg.eval.steps, cfg.eval.seed, device)
    if mcap is not None and cfg.log.mcap:
        parts = [x for x in distributed.gather_main(r) or [] if x is not None]
        if parts:  # rank 0
            with _eval_logger(cfg, mcap, live) as log:
                log.log(parts[0] if len(parts) == 1 else torch.cat(parts))
            if stats is not None and live is not None:
                stats["live"] = log.live_stats
    return _gathered(r, lambda r: r["next", "distance"][:, -1, 0], ())


def spread_rollout(cfg: TrainConfig, actor, stage: StageConfig, n: int, steps: int, seed: int, device,
                   targets: torch.Tensor | None = None):
    """This rank's share of :func:`rollout`'s ``n`` episodes (of ``targets``' rows), with its own seed; None for an
    empty share. One process: ``rollout`` itself."""
    start, count = distributed.share(n)
    if count == 0:
        return None
    if targets is not None:
        targets = targets[start : start + count]
    return rollout(cfg, actor, stage, count, steps, distributed.rank_seed(seed, SEED_STRIDE), device, targets)


def _gathered(r, key_fn, like: tuple[int, ...]) -> torch.Tensor:
    """Every rank's ``key_fn(r)`` (an empty tensor of trailing shape ``like`` for an empty share), concatenated."""
    return distributed.gather_cat(key_fn(r) if r is not None else torch.empty((0, *like)))


def heatmap_targets(roi: S.ROI, z: float, cells: int = 10) -> torch.Tensor:
    """Targets (cells^2, 3) m at the centres of a cells x cells grid over the ROI's xy, at height ``z``."""
    lo, hi = roi.low(), roi.high()
    xs = lo[0] + (torch.arange(cells) + 0.5) * (hi[0] - lo[0]) / cells
    ys = lo[1] + (torch.arange(cells) + 0.5) * (hi[1] - lo[1]) / cells
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1), torch.full((cells * cells,), z)], -1)


def heatmap(cfg: TrainConfig, actor, device, heights=HEIGHTS) -> torch.Tensor:
    """Mean final error (m) for targets at the centres of a 10 x 10 xy grid over the ROI, per height: (3, 10, 10)."""
    stage = replace(eval_stage(cfg), target="uniform", max_steps=cfg.eval.heatmap_steps)
    out = []
    for k, z in enumerate(heights):
        t = heatmap_targets(cfg.env.roi, z)
        r = spread_rollout(cfg, actor, stage, t.shape[0], cfg.eval.heatmap_steps, cfg.eval.seed + 1 + k, device,
                           targets=t)
        out.append(_gathered(r, lambda r: r["next", "distance"][:, -1, 0], ()).reshape(10, 10).cpu())
    return torch.stack(out)


def first_time_below(d: torch.Tensor, threshold: torch.Tensor | float, t: torch.Tensor) -> torch.Tensor:
    """Per row of ``d`` (n, T) (column k at time ``t[k]`` s): the first time d < threshold (n,), NaN if never."""
    hit = d < torch.as_tensor(threshold).reshape(-1, 1)
    idx = hit.to(torch.int8).argmax(1)
    return torch.where(hit.any(1), t[idx], torch.full((d.shape[0],), float("nan")))


def time_to_target(cfg: TrainConfig, actor, device, distance: float = 4e-3, steps: int = TTT_STEPS) -> dict:
    """``eval.n`` episodes of ``steps`` steps from ``distance`` (m) to the target: the mean and std distance per step
    and its 25th, 50th and 75th percentiles over the episodes (µm; the spread a log axis can show), how many fell
    below 10 % of ``distance`` (rise) and below ``eval.reach_radius`` (reach), and when (the means are over the
    episodes that got there)."""
    stage = replace(eval_stage(cfg), target="fixed_distance", target_distance=distance, max_steps=steps)
    r = spread_rollout(cfg, actor, stage, cfg.eval.n, steps, cfg.eval.seed + 7, device)
    d = _gathered(r, lambda r: r["next", "distance"][..., 0], (steps,)).cpu()  # (n, steps)
    t = (torch.arange(steps) + 1) * cfg.env.control_period
    rise = first_time_below(d, 0.1 * distance, t)
    reach = first_time_below(d, cfg.eval.reach_radius, t)
    n = int(d.shape[0])
    return {"distance_m": distance, "steps": steps, "episodes": n, "t_s": [results.seconds(x) for x in t.tolist()],
            "curve_mean_um": results.ums((d.mean(0) * 1e6).tolist()),
            "curve_std_um": results.ums((d.std(0) * 1e6).tolist()) if n > 1 else [0.0] * steps,
            "curve_p25_um": results.ums((d.double().quantile(0.25, dim=0) * 1e6).tolist()),
            "curve_median_um": results.ums((d.double().quantile(0.5, dim=0) * 1e6).tolist()),
            "curve_p75_um": results.ums((d.double().quantile(0.75, dim=0) * 1e6).tolist()),
            "rise_threshold_m": results.metres(0.1 * distance), "rise": results.rate(int((~rise.isnan()).sum()), n),
            "rise_time_s_mean": results.seconds(float(rise.nanmean())),
            "reach_radius_m": results.metres(cfg.eval.reach_radius),
            "reach": results.rate(int((~reach.isnan()).sum()), n),
            "reach_time_s_mean": results.seconds(float(reach.nanmean()))}


def check_fits(cfg: TrainConfig, device: str | None = None) -> torch.device:
    """This rank's evaluation device, once the evaluation's worlds fit in its memory (``microbot.task.memory``):
    called before any folder is made, so a refused evaluation leaves nothing behind."""
    dev = distributed.rank_device(resolve_device(device or cfg.env.device))
    memory.check_evaluation(cfg, dev, max(distributed.share(cfg.eval.n)[1], 1), max(cfg.eval.steps, TTT_STEPS))
    return dev


@space.tells_failed_writes("evaluate again (microbot eval {0})")
def evaluate(run_or_checkpoint: str | Path, cfg: TrainConfig | None = None, out: Path | None = None,
             device: str | None = None, figures: bool = True, record: bool = False,
             live: LiveTarget | None = None) -> dict:
    """Evaluate a run folder, checkpoint or zoo policy; writes eval.json, the figures and ``rollouts/eval.mcap``
    into ``out`` (default: a new ``eval-<run>-<time>`` folder under the logs root; a run's own folder is refused)
    and returns eval.json's content (on every rank). ``record``: the training's own evaluation, written into the
    run folder with its summary.json updated: only the training that made a run writes its record. ``live``
    (``"[HOST:]PORT"``, or the command's ``LiveSession``: the training's server) serves the evaluation's log live
    while it runs."""
    ck = distributed.on_main(load_checkpoint, run_or_checkpoint)
    cfg = cfg or checkpoint_config(ck, str(run_or_checkpoint))
    dev = check_fits(cfg, device)
    label = source_label(run_or_checkpoint)
    out = Path(run_or_checkpoint) if record else distributed.on_main(output_dir, "eval", label, out)
    actor = actor_from(cfg, ck["actor"], dev)
    torch.manual_seed(cfg.seed)
    untrained = make_actor(cfg.ppo, dev, in_features=cfg.env.obs.width)
    stats: dict = {}
    d = final_distances(cfg, actor, dev, mcap=out / "rollouts" / "eval.mcap", live=live, stats=stats)
    d0 = final_distances(cfg, untrained, dev)
    ttt = time_to_target(cfg, actor, dev)
    heat = heatmap(cfg, actor, dev) if cfg.eval.heatmap else None
    result = {"source": str(run_or_checkpoint), **summarise(cfg, d, d0, ttt, heat)} | stats
    if distributed.is_main():
        _write(out, ck, result, heat, figures, record)
    return result


def _write(out: Path, ck: dict, result: dict, heat: torch.Tensor | None, figures: bool, record: bool) -> None:
    """eval.json, the figures and (the training's own evaluation) the run's summary.json."""
    write_json(out / "eval.json", result)
    if figures:  # a rig run's record: its figure headlines the rig's own evaluation (rig_eval.json), not this one
        rig = read_json(out / "rig_eval.json") if record else None
        plots.evaluation(out, ck["state"].get("history", []), heat, result, rig=rig if isinstance(rig, dict) else None)
    summary = read_json(out / "summary.json") if record else None
    if isinstance(summary, dict):
        summary.update({k: result[k] for k in ("final_distance_um_mean", "final_distance_um_std", "n",
                                               "untrained_final_distance_um_mean", "improvement_factor")})
        write_json(out / "summary.json", summary)


def summarise(cfg: TrainConfig, d: torch.Tensor, d0: torch.Tensor, ttt: dict, heat: torch.Tensor | None) -> dict:
    """eval.json's content from the final distances (m) of the trained and untrained policies (keys: RESULTS.md)."""
    um = d.cpu().double() * 1e6
    n = int(d.numel())
    return {
        "n": n, "target": cfg.eval.target, "steps": cfg.eval.steps, "distance_m": cfg.eval.distance,
        "control_period_s": cfg.env.control_period, "seed": cfg.eval.seed,
        "final_distance_um_mean": results.um(um.mean()), "final_distance_um_std": results.um(um.std()),
        "final_distance_um_median": results.um(um.median()), "final_distance_um_p95": results.um(um.quantile(0.95)),
        "final_distance_um_max": results.um(um.max()), "within_50um": results.rate(int((um < 50).sum()), n),
        "untrained_final_distance_um_mean": results.um(d0.double().mean() * 1e6),
        "improvement_factor": results.sig(float(d0.double().mean() / d.double().mean())),
        "time_to_target": ttt, "obs_noise_std_m": cfg.env.obs_noise_std, "obs_quantum_m": cfg.env.obs_quantum,
        "heatmap": None if heat is None else {
            "steps": cfg.eval.heatmap_steps, "cells": list(heat.shape[1:]), "heights_m": list(HEIGHTS),
            "targets_per_height": int(heat[0].numel()), "mean_um": results.um(heat.mean() * 1e6),
            "values_um": [[results.ums(row) for row in plane] for plane in (heat * 1e6).tolist()]},
    }
