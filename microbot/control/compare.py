"""``microbot compare``: the RL policy of a run vs the paper's PID on the same starts, targets and seeds.

Two tests (paper Fig. 4): (a) rise time to a target ``distance`` (default 4 mm) away: the first time the
distance falls to 10 % of its start (90 % of the way covered), with the mean/std distance-vs-time curves of
both controllers; (b) minimum distance to random targets (uniform in the ROI) over an episode. Both controllers
see exactly the same start positions and targets (same seeds, checked). Runs with an observation extension
work: the actor gets the extended observation, the PID the first 6 floats.
Writes ``compare.json`` and, unless disabled, ``compare_rise.png`` (Fig. 4a) and ``compare_min_distance.png``
(Fig. 4b) into the output directory. SI inside; the JSON's ``*_um`` / ``*_mm`` keys say their units.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.control.follower import reset_policy_state
from microbot.control.pid import PIDController
from microbot.curriculum.stage import StageConfig
from microbot.recipes import TrainConfig


def load_rl(run_or_checkpoint: str | Path, device: torch.device | str = "cpu") -> tuple[TrainConfig, torch.nn.Module]:
    """The run's resolved config and its trained actor (weights from ``load_checkpoint``)."""
    from microbot.control.ppo import make_actor
    from microbot.train import checkpoint_config, load_checkpoint, observation_size

    ck = load_checkpoint(run_or_checkpoint)
    cfg = checkpoint_config(ck)
    actor = make_actor(cfg.ppo, device, in_features=observation_size(cfg))
    actor.load_state_dict(ck["actor"])
    return cfg, actor


class _MicrobotObservation(nn.Module):
    """Feeds only the spec's 6 floats [MR, target] of a (possibly extended) observation to ``inner``."""

    def __init__(self, inner: nn.Module):
        super().__init__()
        self.inner = inner

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.inner(observation[..., :6])


def require_spec_observation(cfg: TrainConfig, what: str) -> None:
    """The follower and navigation feed the spec's 6-float observation; a run with an extension needs more."""
    if cfg.env.obs_extension != "none" or cfg.env.obs_target_error:
        raise NotImplementedError(f"{what}: the run uses env.obs_extension={cfg.env.obs_extension!r}, "
                                  f"env.obs_target_error={cfg.env.obs_target_error}; only 6-float observation "
                                  "policies are supported here (compare supports them)")


def make_pid(env, cfg: TrainConfig) -> TensorDictModule:
    """The paper's PID for ``env``'s field (its baked grid), current bound and control period."""
    base = env.base_env
    pid = PIDController(base.sim.grid, roi=base.roi, i_max=cfg.env.i_max, dt=cfg.env.control_period)
    return TensorDictModule(_MicrobotObservation(pid), in_keys=["observation"], out_keys=["action"])


def _env(cfg: TrainConfig, stage: StageConfig, n: int, seed: int, device):
    from microbot.train import build_env, evaluation_config

    return build_env(evaluation_config(cfg, stage), device, num_worlds=n, seed=seed)


def _episodes(cfg: TrainConfig, policies: dict, stage: StageConfig, n: int, steps: int, seed: int, device) -> dict:
    """Distances (n, steps + 1) m per controller, from identical starts and targets: every controller's env is
    built and reset with the same seeds (env generator, torch's for the target samplers), which is checked."""
    starts = targets = None
    out = {}
    for name, make_policy in policies.items():
        env = _env(cfg, stage, n, seed, device)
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
        d0 = r[:, 0].get("distance")
        out[name] = torch.cat([d0, r.get(("next", "distance"))[..., 0]], dim=1).cpu()
    out["_starts"], out["_targets"] = starts.cpu(), targets.cpu()
    return out


def first_time_below(d: torch.Tensor, threshold: torch.Tensor, dt: float) -> torch.Tensor:
    """Per row of ``d`` (n, T + 1) (column t at time t * dt s): first time d <= threshold (n,), NaN if never."""
    hit = d <= threshold.reshape(-1, 1)
    t = hit.to(torch.int8).argmax(1).to(torch.float32) * dt
    return torch.where(hit.any(1), t, torch.full_like(t, float("nan")))


def _stats_um(x: torch.Tensor) -> dict:
    return {"mean": float(x.mean() * 1e6), "std": float(x.std() * 1e6) if x.numel() > 1 else 0.0,
            "median": float(x.median() * 1e6), "values": (x * 1e6).tolist()}


def compare(run_or_checkpoint: str | Path, out: Path | None = None, n: int = 10, distance: float = 4e-3,
            steps: int = 60, random_steps: int = 100, seed: int = 12345, device: str = "cpu",
            figures: bool = True) -> dict:
    """RL (the run's actor) vs PID; writes ``compare.json`` (+ figures) into ``out`` and returns its content."""
    if n < 1 or steps < 1 or random_steps < 1 or not distance > 0:
        raise ValueError("n, steps and random_steps must be >= 1 and distance > 0 (m)")
    cfg, actor = load_rl(run_or_checkpoint, device)
    src = Path(run_or_checkpoint)
    out = Path(out) if out is not None else (src if src.is_dir() else src.parent.parent)
    out.mkdir(parents=True, exist_ok=True)
    dt = cfg.env.control_period
    policies = {"rl": lambda env: actor, "pid": lambda env: make_pid(env, cfg)}

    rise_stage = StageConfig(max_steps=steps, target="fixed_distance", target_distance=distance, reward="dense")
    rise = _episodes(cfg, policies, rise_stage, n, steps, seed, device)
    rand_stage = StageConfig(max_steps=random_steps, target="uniform", reward="dense")
    rand = _episodes(cfg, policies, rand_stage, n, random_steps, seed + 1, device)

    result = {"run": str(run_or_checkpoint), "n": n, "seed": seed, "control_period_s": dt,
              "field_model": cfg.env.field_model, "rise": {"distance_mm": distance * 1e3, "steps": steps,
                                                            "t_s": [k * dt for k in range(steps + 1)]},
              "min_distance": {"steps": random_steps}}
    for name in ("rl", "pid"):
        d = rise[name]
        d0 = d[:, 0]
        t90 = first_time_below(d, 0.1 * d0, dt)
        t50 = first_time_below(d, 0.5 * d0, dt)
        result["rise"][name] = {
            "rise_time_s_mean": float(t90.nanmean()), "rise_fraction": float((~t90.isnan()).float().mean()),
            "half_time_s_mean": float(t50.nanmean()), "final_distance_um_mean": float(d[:, -1].mean() * 1e6),
            "curve_mean_um": (d.mean(0) * 1e6).tolist(), "curve_std_um": (d.std(0) * 1e6).tolist()
            if n > 1 else [0.0] * (steps + 1),
        }
        m = rand[name][:, 1:].min(1).values
        result["min_distance"][name] = {f"{k}_um" if k != "values" else "values_um": v for k, v in _stats_um(m).items()}
    result["rise"]["starts_mm"] = (rise["_starts"] * 1e3).tolist()
    result["rise"]["targets_mm"] = (rise["_targets"] * 1e3).tolist()
    result["min_distance"]["targets_mm"] = (rand["_targets"] * 1e3).tolist()
    rl_t, pid_t = result["rise"]["rl"]["rise_time_s_mean"], result["rise"]["pid"]["rise_time_s_mean"]
    # ratios of means over the episodes that got there (see each rise_fraction: a controller that rarely rises
    # has a mean over few episodes); the half-way time is reached by nearly every episode of both
    result["rise_time_ratio_rl_over_pid"] = rl_t / pid_t if pid_t > 0 else None  # NaN > 0 is False
    rl_h, pid_h = result["rise"]["rl"]["half_time_s_mean"], result["rise"]["pid"]["half_time_s_mean"]
    result["half_time_ratio_rl_over_pid"] = rl_h / pid_h if pid_h > 0 else None
    (out / "compare.json").write_text(json.dumps(result, indent=1))
    if figures:
        _figures(out, result)
    return result


def _figures(out: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    t = result["rise"]["t_s"]
    for name, colour in (("rl", "tab:blue"), ("pid", "tab:orange")):
        m = torch.tensor(result["rise"][name]["curve_mean_um"])
        s = torch.tensor(result["rise"][name]["curve_std_um"])
        ax.plot(t, m / 1e3, color=colour, label=name.upper())
        ax.fill_between(t, ((m - s) / 1e3).clamp_min(0), (m + s) / 1e3, color=colour, alpha=0.25)
    ax.set_xlabel("time (s)"), ax.set_ylabel("distance to target (mm)")
    ax.set_title(f"{result['rise']['distance_mm']:g} mm target, n = {result['n']}"), ax.legend()
    fig.tight_layout(), fig.savefig(out / "compare_rise.png", dpi=120), plt.close(fig)

    fig, ax = plt.subplots(figsize=(3.6, 3.2))
    vals = [result["min_distance"][k]["values_um"] for k in ("rl", "pid")]
    ax.boxplot(vals, showmeans=True)
    ax.set_xticks([1, 2], ["RL", "PID"])
    ax.set_ylabel("minimum distance (µm)"), ax.set_title("random targets")
    fig.tight_layout(), fig.savefig(out / "compare_min_distance.png", dpi=120), plt.close(fig)


# --- the `microbot compare` command ----------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("run", help="a run directory (logs/<run>) or a checkpoint .pt")
    parser.add_argument("--out", help="write compare.json and figures here (default: the run directory)")
    parser.add_argument("--n", type=int, default=10, help="episodes per test (paper: 10)")
    parser.add_argument("--distance-mm", type=float, default=4.0, help="rise-time target distance (mm)")
    parser.add_argument("--steps", type=int, default=60, help="control steps of a rise-time episode")
    parser.add_argument("--random-steps", type=int, default=100, help="control steps of a random-target episode")
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-figures", action="store_true")


def run(args) -> int:
    try:
        r = compare(args.run, out=Path(args.out) if args.out else None, n=args.n, distance=args.distance_mm * 1e-3,
                    steps=args.steps, random_steps=args.random_steps, seed=args.seed, device=args.device,
                    figures=not args.no_figures)
    except (FileNotFoundError, ValueError) as e:
        print(f"microbot compare: {e}")
        return 2
    brief = {name: {"rise_time_s": r["rise"][name]["rise_time_s_mean"],
                    "rise_fraction": r["rise"][name]["rise_fraction"],
                    "min_distance_um_mean": r["min_distance"][name]["mean_um"]} for name in ("rl", "pid")}
    print(json.dumps(brief, indent=1))
    return 0
