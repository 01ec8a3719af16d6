"""The memory check's estimate (``microbot.task.memory``) against the real peak of training runs on the CPU.

Each size runs in a fresh process: the quickstart recipe for one batch (``ppo.total_frames = num_worlds x
rollout_steps``, one epoch), with its MCAP log and TensorBoard scalars as usual. The peak is the process's peak
resident memory (``VmHWM``) minus its resident memory just before ``train`` (after the imports), which is what
the estimate stands for: the memory the run adds, compared with MemAvailable.

    python benchmarks/memory.py [WORLDSxSTEPS[:MINIBATCH] ...]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

SIZES = ["256x20", "1024x20", "4096x5", "4096x20", "4096x40", "8192x20", "4096x20:16384"]


def _status(key: str) -> int:
    """``VmRSS`` (resident now) or ``VmHWM`` (its peak) of this process, bytes. Not ``ru_maxrss``: Linux carries
    the peak of the process that started this one over ``exec`` into it."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(key + ":"))


def child(size: str) -> None:
    from microbot.apps.training.train import train
    from microbot.recipes import load_recipe
    from microbot.task import memory

    shape, _, minibatch = size.partition(":")
    worlds, steps = (int(v) for v in shape.split("x"))
    args = [f"env.num_worlds={worlds}", f"ppo.rollout_steps={steps}", f"ppo.total_frames={worlds * steps}",
            "ppo.epochs=1", *([f"ppo.minibatch_size={minibatch}"] if minibatch else [])]
    cfg = load_recipe("quickstart", args)
    est = memory.estimate(cfg, "cpu")
    base, t = _status("VmRSS"), time.perf_counter()
    train(cfg, run=tempfile.mkdtemp(prefix="memory-bench-"), progress=False)
    peak = _status("VmHWM") - base
    print(json.dumps({"size": size, "estimate": est.total, "peak": peak, "base": base,
                      "parts": est.parts, "seconds": round(time.perf_counter() - t, 1)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", default=SIZES, help="WORLDSxSTEPS[:MINIBATCH]")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child)
    mib = 2**20
    print(f"cpu cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    t = time.perf_counter()  # first, so that the children's peak below is this probe's
    out = subprocess.run([sys.executable, "-m", "microbot", "train", "quickstart", "env.num_worlds=100000000"],
                         capture_output=True, text=True, cwd=tempfile.mkdtemp(prefix="memory-probe-"))
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"`microbot train quickstart env.num_worlds=100000000`: exit {out.returncode} after "
          f"{time.perf_counter() - t:.1f} s (imports included), peak {peak:.0f} MiB: "
          f"{out.stderr.strip().splitlines()[-1]}\n")
    print("| worlds x steps (minibatch) | estimate MiB | measured peak MiB | estimate / peak | s |")
    print("|---|---|---|---|---|")
    for size in args.sizes:
        out = subprocess.run([sys.executable, __file__, "--child", size], capture_output=True, text=True)
        if out.returncode:
            print(f"| {size} | failed: {out.stderr.strip().splitlines()[-1]} | | | |")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"| {size} | {r['estimate'] / mib:.0f} | {r['peak'] / mib:.0f} | {r['estimate'] / r['peak']:.2f} | "
              f"{r['seconds']} |", flush=True)
        print("    parts MiB: " + ", ".join(f"{k} {v / mib:.0f}" for k, v in r["parts"].items()), file=sys.stderr)


if __name__ == "__main__":
    main()
