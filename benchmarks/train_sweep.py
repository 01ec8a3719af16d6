"""Train one recipe under several override sets, side by side in one process, and tabulate what each reached.

    python benchmarks/train_sweep.py stage4_fixed_distance \
        --set "ppo.lr=3e-4" --set "ppo.lr=1e-3 ppo.gamma=0.95" --common "ppo.total_frames=5000000"

For each set: PPO frames/s (collect + learn), wall time, the training episodes' final distance (first -> last
batch) and the deterministic evaluation (eval.json: mean final distance, untrained, improvement). Writes JSON
lines to --out.
"""
from __future__ import annotations

import argparse
import json
import time

from microbot.apps.evaluation.evaluate import evaluate
from microbot.apps.training.train import train
from microbot.recipes import load_recipe


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe")
    ap.add_argument("--set", action="append", default=[], help="space-separated overrides for one variant")
    ap.add_argument("--common", default="", help="overrides applied to every variant")
    ap.add_argument("--no-eval", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    for variant in args.set or [""]:
        overrides = args.common.split() + variant.split()
        cfg = load_recipe(args.recipe, overrides)
        t = time.perf_counter()
        run = train(cfg, progress=False)
        wall = time.perf_counter() - t
        s = json.loads((run / "summary.json").read_text())
        row = {"variant": variant, "frames": s["frames"], "wall_s": round(wall, 1), "frames_per_s": s["frames_per_s"],
               "train_first_um": s["train_final_distance_um_first"], "train_last_um": s["train_final_distance_um_last"],
               "run": str(run)}
        if not args.no_eval:
            e = evaluate(run, figures=False)
            row.update(eval_um=e["final_distance_um_mean"], eval_std_um=e["final_distance_um_std"],
                       untrained_um=e["untrained_final_distance_um_mean"])
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
    print(f"\n{'variant':50s} {'frames':>9} {'fps':>9} {'wall s':>7} {'train um':>17} {'eval um':>9} {'untrained':>9}")
    for r in rows:
        print(f"{r['variant'][:50]:50s} {r['frames']:9d} {r['frames_per_s']:9.0f} {r['wall_s']:7.1f} "
              f"{r['train_first_um']:8.0f}->{r['train_last_um']:<8.0f} {r.get('eval_um', float('nan')):9.0f} "
              f"{r.get('untrained_um', float('nan')):9.0f}")


if __name__ == "__main__":
    main()
