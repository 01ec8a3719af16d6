"""RL vs PID on the same starts, targets and seeds (paper Fig. 4): ``microbot compare RUN``.

Two tests: (a) rise time to a target ``distance`` (default 4 mm) away: the first time the distance falls to 10 %
of its start (90 % of the way covered), with the mean/std distance-vs-time curves of every controller; (b) minimum
distance to random targets (uniform in the ROI) over an episode. All controllers see exactly the same start
positions and targets (same seeds, checked), each in the run's own world (its field model, camera, observation
terms). Controllers: ``rl`` (the run's actor) and the PIDs in ``pids`` (name -> gains; default the paper's).
Writes ``compare.json`` (strict JSON; every key in RESULTS.md) and, unless disabled, ``compare_rise.png`` and
``compare_min_distance.png``. SI inside; the JSON's ``*_um`` / ``*_mm`` keys say their units. A ratio of mean times
is given only where both controllers got there in enough episodes (``microbot.apps.results.ratio``).
"""
from __future__ import annotations

from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.apps import plots, results
from microbot.control import reset_policy_state
from microbot.curriculum import StageConfig
from microbot.files.jsonio import write_json
from microbot.recipes import TrainConfig
from microbot.runs import load_policy, make_pid, output_dir, source_label
from microbot.task import build_env, evaluation_config, resolve_device

PAPER_PID = {"kp": 50.0, "ki": 10.0, "kd": 20.0}
OUTPUTS = ("compare.json", "compare_rise.png", "compare_min_distance.png")


def episodes(cfg: TrainConfig, policies: dict, stage: StageConfig, n: int, steps: int, seed: int, device) -> dict:
    """Distances (n, steps + 1) m per controller, from identical starts and targets: every controller's env is
    built and reset with the same seeds (env generator, torch's for the target samplers), which is checked."""
    starts = targets = None
    out = {}
    for name, make_policy in policies.items():
        env = build_env(evaluation_config(cfg, stage), device, num_worlds=n, seed=seed)
        policy = make_policy(env)
        torch.manual_seed(seed)
        td = env.reset()
        if starts is None:
            starts, targets = td.get("mr_pos").clone(), td.get("target_pos").clone()
        elif not (torch.equal(td.get("mr_pos"), starts) and torch.equal(td.get("target_pos"), targets)):
            raise RuntimeError(f"{name}: starts or targets differ from the first controller's under the same seed")
        reset_policy_state(policy)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            r = env.rollout(steps, policy, tensordict=td, auto_reset=False, break_when_any_done=False)
        if not torch.equal(r[:, 0].get("target_pos"), targets):
            raise RuntimeError(f"{name}: the target changed during a fixed-target episode")
        out[name] = torch.cat([r[:, 0].get("distance"), r.get(("next", "distance"))[..., 0]], dim=1).cpu()
    out["_starts"], out["_targets"] = starts.cpu(), targets.cpu()
    return out


def first_time_below(d: torch.Tensor, threshold: torch.Tensor, dt: float) -> torch.Tensor:
    """Per row of ``d`` (n, T + 1) (column t at time t * dt s): first time d <= threshold (n,), NaN if never."""
    hit = d <= threshold.reshape(-1, 1)
    t = hit.to(torch.int8).argmax(1).to(torch.float32) * dt
    return torch.where(hit.any(1), t, torch.full_like(t, float("nan")))


def _stats_um(x: torch.Tensor) -> dict:
    x = x.double() * 1e6
    return {"mean_um": results.um(x.mean()), "std_um": results.um(x.std()) if x.numel() > 1 else 0.0,
            "median_um": results.um(x.median()), "values_um": results.ums(x.tolist())}


def _rise(d: torch.Tensor, dt: float, steps: int) -> dict:
    """One controller's rise-time test: how many episodes got to 10 % (rise) and 50 % (half) of their start
    distance, when (means over those that did), and the distance curve (µm)."""
    d0 = d[:, 0]
    t90, t50 = first_time_below(d, 0.1 * d0, dt), first_time_below(d, 0.5 * d0, dt)
    n = d.shape[0]
    return {"rise_reached": results.rate(int((~t90.isnan()).sum()), n),
            "rise_time_s_mean": results.seconds(float(t90.nanmean())),
            "half_reached": results.rate(int((~t50.isnan()).sum()), n),
            "half_time_s_mean": results.seconds(float(t50.nanmean())),
            "final_distance_um_mean": results.um(float(d[:, -1].double().mean() * 1e6)),
            "rise_times_s": [results.seconds(x) for x in t90.tolist()],
            "curve_mean_um": results.ums((d.double().mean(0) * 1e6).tolist()),
            "curve_std_um": results.ums((d.double().std(0) * 1e6).tolist()) if n > 1 else [0.0] * (steps + 1)}


def ratios(rise: dict, controllers: list[str]) -> dict:
    """RL's mean rise and half-way times over each PID's, ``<what>_rl_over_<pid>``: each mean is over the episodes
    that got there, so a ratio is given only where both sides got there often enough (``results.ratio``)."""
    out = {}
    for pid in controllers:
        if pid == "rl":
            continue
        for what in ("rise", "half"):
            a, b = rise["rl"], rise[pid]
            out[f"{what}_time_rl_over_{pid}"] = results.ratio(
                a[f"{what}_time_s_mean"], b[f"{what}_time_s_mean"], a[f"{what}_reached"]["count"],
                b[f"{what}_reached"]["count"], "rl", pid)
    return out


def compare(run_or_checkpoint: str | Path, out: Path | None = None, n: int = 10, distance: float = 4e-3,
            steps: int = 60, random_steps: int = 100, seed: int = 12345, device: str = "cpu",
            figures: bool = True, pids: dict[str, dict] | None = None) -> dict:
    """RL (the run's actor) vs the PIDs; writes ``compare.json`` (+ figures) into ``out`` (default: a new
    ``compare-<run>-<time>`` folder under the logs root; a run's own folder is refused) and returns its content."""
    if n < 1 or steps < 1 or random_steps < 1 or not distance > 0:
        raise ValueError("n, steps and random_steps must be >= 1 and distance > 0 (m)")
    dev = resolve_device(device)
    source = load_policy(run_or_checkpoint, dev)
    if source.is_pid:
        raise ValueError("compare needs a trained run or checkpoint (it compares it with the PID)")
    cfg = source.config
    out = output_dir("compare", source_label(run_or_checkpoint), out)
    dt = cfg.env.control_period
    policies = {"rl": source.make}
    for name, gains in (pids or {"pid": PAPER_PID}).items():
        policies[name] = lambda env, g=gains: make_pid(env, **g)
    rise_stage = StageConfig(max_steps=steps, target="fixed_distance", target_distance=distance, reward="dense")
    rise = episodes(cfg, policies, rise_stage, n, steps, seed, dev)
    rand = episodes(cfg, policies, StageConfig(max_steps=random_steps, target="uniform", reward="dense"), n,
                    random_steps, seed + 1, dev)
    result = {"source": str(run_or_checkpoint), "n": n, "seed": seed, "control_period_s": dt,
              "field_model": cfg.env.field_model, "controllers": list(policies),
              "pid_gains": pids or {"pid": PAPER_PID},
              "rise": {"distance_mm": results.mm(distance * 1e3), "steps": steps,
                       "t_s": [results.seconds(k * dt) for k in range(steps + 1)]},
              "min_distance": {"steps": random_steps}}
    for name in policies:
        result["rise"][name] = _rise(rise[name], dt, steps)
        result["min_distance"][name] = _stats_um(rand[name][:, 1:].min(1).values)
    result["rise"]["starts_mm"] = [[results.mm(x) for x in p] for p in (rise["_starts"] * 1e3).tolist()]
    result["rise"]["targets_mm"] = [[results.mm(x) for x in p] for p in (rise["_targets"] * 1e3).tolist()]
    result["min_distance"]["targets_mm"] = [[results.mm(x) for x in p] for p in (rand["_targets"] * 1e3).tolist()]
    result["ratios"] = ratios(result["rise"], list(policies))
    write_json(out / "compare.json", result)
    if figures:
        plots.compare(out, result)
    return result
