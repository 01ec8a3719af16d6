"""The PPO update on several ranks: time per minibatch update of the one-process update (one CUDA graph) and of the
sharded one (two CUDA graphs around an eager gradient all-reduce, ``make_update(average_grads=...)``), the
all-reduce alone, and the numbers behind a scaling estimate (parameters, bytes all-reduced per update).

    python benchmarks/ddp_update.py [--minibatch 131072] [--inputs 9]      # one GPU: a one-rank NCCL group
    torchrun --nproc-per-node N benchmarks/ddp_update.py                   # N GPUs: each rank a 1/N shard

Without CUDA it runs on the CPU through gloo (a check of the script, not a figure to report).

Prints one JSON line (rank 0); ``--json FILE`` writes it too.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import time

import torch
import torch.distributed as dist
from tensordict import TensorDict

from microbot.control.ppo import PPOConfig, make_actor, make_critic, make_loss, make_optimizer, make_update


def shard_batch(n: int, inputs: int, device) -> TensorDict:
    g = torch.Generator(device=device).manual_seed(0)
    return TensorDict({
        "observation": torch.rand(n, inputs, device=device, generator=g) * 2 - 1,
        "action": torch.rand(n, 8, device=device, generator=g) * 1.8 - 0.9,
        "action_log_prob": torch.randn(n, device=device, generator=g),
        "advantage": torch.randn(n, 1, device=device, generator=g),
        "value_target": torch.randn(n, 1, device=device, generator=g),
    }, batch_size=[n], device=device)


def seconds_per_call(fn, calls: int, device: torch.device) -> float:
    sync = torch.cuda.synchronize if device.type == "cuda" else lambda: None
    for _ in range(5):  # warm-up and CUDA-graph capture
        fn()
    sync()
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    sync()
    return (time.perf_counter() - t) / calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minibatch", type=int, default=131072, help="global minibatch (frames); each rank gets 1/N")
    ap.add_argument("--inputs", type=int, default=9)
    ap.add_argument("--calls", type=int, default=50)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if "RANK" not in os.environ:  # one process: a one-rank group, so the all-reduce is the backend's own call
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            os.environ.update(RANK="0", WORLD_SIZE="1", LOCAL_RANK="0", MASTER_ADDR="127.0.0.1",
                              MASTER_PORT=str(s.getsockname()[1]))
    local = int(os.environ["LOCAL_RANK"])
    if torch.cuda.is_available():
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
        dist.init_process_group("nccl", device_id=device)
    else:
        device = torch.device("cpu")
        dist.init_process_group("gloo")
    world = dist.get_world_size()
    shard = args.minibatch // world
    batch = shard_batch(shard, args.inputs, device)

    def build(average_grads):
        torch.manual_seed(0)
        cfg = PPOConfig(minibatch_size=shard)
        actor, critic = make_actor(cfg, device, args.inputs), make_critic(cfg, device, args.inputs)
        loss, _ = make_loss(actor, critic, cfg, normalize_advantage=average_grads is None)
        return loss, make_update(loss, make_optimizer(loss, cfg, device), cfg, device, average_grads=average_grads)

    def all_reduce_mean(flat: torch.Tensor) -> None:
        dist.all_reduce(flat)
        flat.div_(world)

    loss, plain = build(None)
    params = sum(p.numel() for p in loss.parameters())
    _, split_noop = build(lambda flat: None)
    _, sharded = build(all_reduce_mean)
    grads = sharded.grads
    row = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu", "ranks": world,
        "minibatch": args.minibatch, "shard": shard,
        "inputs": args.inputs, "parameters": params, "allreduce_bytes": grads.numel() * grads.element_size(),
        "plain_update_ms": 1e3 * seconds_per_call(lambda: plain(batch), args.calls, device),
        "split_update_no_allreduce_ms": 1e3 * seconds_per_call(lambda: split_noop(batch), args.calls, device),
        "sharded_update_ms": 1e3 * seconds_per_call(lambda: sharded(batch), args.calls, device),
        "allreduce_ms": 1e3 * seconds_per_call(lambda: dist.all_reduce(grads), args.calls, device),
    }
    if dist.get_rank() == 0:
        print(json.dumps(row))
        if args.json:
            with open(args.json, "w") as f:
                json.dump(row, f, indent=1)
    dist.destroy_process_group()


if __name__ == "__main__":
    main()
