"""PPO training frames/s with and without MCAP rollout logging, same process, runs alternating (target <= 5 %).

    python benchmarks/logging_train_overhead.py RECIPE [overrides ...] [--repeats 2] [--every 10 1]

Each repeat trains the recipe once with ``log.mcap=false`` and once per ``--every`` value with ``log.mcap=true
log.mcap_every=N`` (default sampling: ``log.mcap_worlds`` = 4 worlds per logged batch). Frames/s is frames over
the run's wall time (collect + learn + logging + checkpoints); medians over repeats are compared. The run's own
``summary.json`` also times the training loop's calls to ``RolloutLogger.log`` (``mcap_log_s``): that share is
printed too, and is the figure to trust where run-to-run noise exceeds the overhead (a busy CPU).
"""
from __future__ import annotations

import argparse
import json
import statistics

import torch

from microbot.apps.training.train import train
from microbot.recipes import load_recipe


def fps(recipe: str, overrides: list[str]) -> tuple[float, float]:
    """(frames/s, share of the wall time spent inside RolloutLogger.log in the training loop)."""
    run = train(load_recipe(recipe, [*overrides, "eval.after_train=false", "log.tensorboard=false"]), progress=False)
    s = json.loads((run / "summary.json").read_text())
    return s["frames_per_s"], s.get("mcap_log_s", 0.0) / s["wall_s"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe")
    ap.add_argument("overrides", nargs="*")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--every", type=int, nargs="+", default=[10, 1])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    variants = {"off": ["log.mcap=false"],
                **{f"every_{n}": ["log.mcap=true", f"log.mcap_every={n}"] for n in args.every}}
    got: dict[str, list[float]] = {k: [] for k in variants}
    share: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.repeats):
        for name, extra in variants.items():
            f, sh = fps(args.recipe, [*args.overrides, *extra])
            got[name].append(f)
            share[name].append(sh)
            print(name, f"{f:.0f} frames/s, {100 * sh:.3f} % of the wall time in RolloutLogger.log", flush=True)
    base = statistics.median(got["off"])
    out = {"device": torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu", "recipe": args.recipe,
           "overrides": args.overrides, "frames_per_s": {k: statistics.median(v) for k, v in got.items()},
           "overhead_percent": {k: 100 * (1 - statistics.median(v) / base) for k, v in got.items() if k != "off"},
           "in_logger_percent": {k: 100 * statistics.median(v) for k, v in share.items() if k != "off"}}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
