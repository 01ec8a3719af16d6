"""The trained policy's action for the rig loop, on one CPU core: the observation builder plus the actor on one
world, as RealEAS steps it (deterministic action), median and p99 over many calls.

    python benchmarks/inference.py [RUN_OR_CHECKPOINT] --calls 2000 --json inference.json
Without a run it times a fresh actor of the default size with the target-error observation (the same network).
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.control import PPOConfig, make_actor
from microbot.control.deploy import deterministic_actor
from microbot.curriculum import ObservationBuilder, ObservationConfig
from microbot.runs import load_policy
from microbot.spec import ROI


def time_calls(policy, obs_cfg: ObservationConfig, calls: int) -> dict:
    """Median / p99 / max ms of observation builder + policy on one world (after 100 warm-up calls)."""
    builder = ObservationBuilder(obs_cfg, roi=ROI(), control_period=0.05)
    td = TensorDict({"mr_pos_observed": torch.zeros(1, 3), "target_pos": torch.full((1, 3), 1e-3)}, [1])
    builder._reset(td, td)
    times = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for k in range(calls + 100):
            td.set("mr_pos_observed", torch.rand(1, 3) * 1e-3)
            t = time.perf_counter()
            builder._step(td, td)
            policy(td)
            if k >= 100:
                times.append(time.perf_counter() - t)
    times.sort()
    return {"median_ms": statistics.median(times) * 1e3, "p99_ms": times[int(0.99 * len(times))] * 1e3,
            "max_ms": times[-1] * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    obs_cfg = ObservationConfig(terms=["mr_pos", "target_pos", "velocity", "target_error"])
    actor = make_actor(PPOConfig(), "cpu", obs_cfg.width)
    if a.run:
        source = load_policy(a.run)
        obs_cfg, actor = source.observation, make_actor(source.config.ppo, "cpu", source.observation.width)
    out = {"threads": a.threads, "inputs": obs_cfg.width, "calls": a.calls}
    for name, policy in (("actor", actor), ("deterministic_actor", deterministic_actor(actor))):
        out[name] = time_calls(policy, obs_cfg, a.calls)
    print(json.dumps(out))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
