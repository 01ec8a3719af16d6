"""PPO learner throughput: minibatch gradient steps per second (samples/s) for the paper's actor + critic,
eager vs CUDA-graph replay (``ppo.cudagraph``), over minibatch sizes; side by side in one run.

    python benchmarks/ppo_learner.py [--sizes 8192 32768 131072 262144] [--batch 2097152] [--json out.json]

A "pass" is one shuffle of a synthetic batch shaped like a collected one (the keys ``train.learn`` gathers);
frames/s at E epochs is samples/s / E.
"""
from __future__ import annotations

import argparse
import json
import time

import torch
from tensordict import TensorDict

from microbot.control.ppo import PPOConfig, make_actor, make_critic, make_loss, make_optimizer, make_update


def synthetic_batch(n: int, device) -> TensorDict:
    g = torch.Generator(device=device).manual_seed(0)
    action = torch.rand(n, 8, device=device, generator=g) * 1.8 - 0.9
    return TensorDict({
        "observation": torch.rand(n, 6, device=device, generator=g) * 2 - 1, "action": action,
        "action_log_prob": torch.randn(n, device=device, generator=g),
        "advantage": torch.randn(n, 1, device=device, generator=g),
        "value_target": torch.randn(n, 1, device=device, generator=g),
    }, batch_size=[n], device=device)


def samples_per_s(mb: int, batch: TensorDict, cudagraph: bool, device, passes: int = 3) -> float:
    cfg = PPOConfig(minibatch_size=mb, cudagraph=cudagraph)
    actor, critic = make_actor(cfg, device), make_critic(cfg, device)
    loss, _ = make_loss(actor, critic, cfg)
    update = make_update(loss, make_optimizer(loss, cfg, device), cfg, device)
    n = batch.shape[0]

    def one_pass() -> int:
        perm = torch.randperm(n, device=device)
        steps = 0
        for s in range(0, n - mb + 1, mb):
            lo, lc = update(batch[perm[s : s + mb]])
            steps += 1
        float(lo)  # sync
        return steps * mb

    one_pass()  # warm-up (and graph capture)
    t = time.perf_counter()
    done = sum(one_pass() for _ in range(passes))
    return done / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8192, 32768, 131072, 262144])
    ap.add_argument("--batch", type=int, default=2_097_152)
    ap.add_argument("--epochs", type=int, nargs="+", default=[10, 5, 4])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.backends.cuda.matmul.allow_tf32 = True
    batch = synthetic_batch(args.batch, device)
    name = torch.cuda.get_device_name() if device.type == "cuda" else "cpu"
    rows = []
    for mb in args.sizes:
        for graph in ((False, True) if device.type == "cuda" else (False,)):
            sps = samples_per_s(mb, batch, graph, device)
            rows.append({"device": name, "minibatch": mb, "cudagraph": graph, "samples_per_s": sps,
                         **{f"frames_per_s_{e}_epochs": sps / e for e in args.epochs}})
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
