"""Robustness: a trained policy's error when a physical parameter of every test world is off its nominal value
(``microbot robustness RUN``): the sim-to-real mismatch a policy tolerates, per parameter."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.apps import plots, results
from microbot.apps.choices import FACTORS, PARAMETERS
from microbot.curriculum import RandomizeConfig
from microbot.files.jsonio import write_json
from microbot.runs import load_policy, output_dir, source_label
from microbot.task import build_env, evaluation_config, resolve_device

__all__ = ["FACTORS", "OUTPUTS", "PARAMETERS", "final_error", "robustness_curve"]
OUTPUTS = ("robustness.json", "robustness.png")


def robustness_curve(run_or_checkpoint: str | Path, params: list[str], factors: list[float], out: Path | None = None,
                     n: int = 64, device: str = "cpu", figures: bool = True) -> dict:
    """Mean final error (m) of a trained policy when ``param`` is ``factor`` x nominal in every test world.

    Factors apply to moment, buoyancy, field_gain (all coils), drag_scale and friction (nominal 0.3 and 1).
    Episodes as the run's ``eval`` section (targets, steps, held-out seed); training randomisation is off.
    Writes ``robustness.json`` and ``robustness.png`` in ``out`` (default: a new ``robustness-<run>-<time>`` folder
    under the logs root); returns the json content (keys in RESULTS.md).
    """
    for p in params:
        if p not in PARAMETERS:
            raise ValueError(f"robustness parameter {p!r}: choose from {', '.join(PARAMETERS)}")
    if not factors or any(not f >= 0 for f in factors):
        raise ValueError(f"factors must be a non-empty list of values >= 0, got {factors}")
    if n < 1:
        raise ValueError(f"n must be >= 1 episodes, got {n}")
    dev = resolve_device(device)
    source = load_policy(run_or_checkpoint, dev)
    if source.is_pid:
        raise ValueError("robustness needs a trained run or checkpoint")
    cfg = replace(evaluation_config(source.config), randomize=RandomizeConfig())
    curves: dict[str, list[float]] = {}
    for p in params:
        curves[p] = []
        for f in factors:
            env = build_env(cfg, dev, num_worlds=n, seed=cfg.eval.seed)
            base = env.base_env
            mr = base.cfg.mr
            nominal = {"moment": mr.moment, "buoyancy": mr.buoyancy, "field_gain": 1.0, "drag_scale": 1.0,
                       "friction": base.cfg.friction}[p]
            base.set_params(**{p: nominal * f})
            curves[p].append(float(final_error(env, source.make(env), cfg.eval.steps, cfg.eval.seed).mean()))
    result = {"source": str(run_or_checkpoint), "factors": list(factors), "n": n, "target": cfg.eval.target,
              "distance_m": cfg.eval.distance, "steps": cfg.eval.steps, "control_period_s": cfg.env.control_period,
              "seed": cfg.eval.seed,
              "final_distance_um": {k: results.ums(v * 1e6 for v in c) for k, c in curves.items()}}
    out = output_dir("robustness", source_label(run_or_checkpoint), out)
    write_json(out / "robustness.json", result)
    if figures:
        plots.robustness(out / "robustness.png", result)
    return result


def final_error(env, actor, steps: int, seed: int) -> torch.Tensor:
    """Final distances (m) of one deterministic episode per world."""
    torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        r = env.rollout(steps, actor, auto_reset=True, break_when_any_done=False)
    return r["next", "distance"][:, -1, 0]
