"""Closing the sim-to-rig gap two ways on the virtual rig (realistic mismatch, virtual clock), side by side: fine-tuning
on the rig vs sysid -> sim retrain (``microbot.apps.rig.compare``), per seed from ``zoo:chain_fast-s<seed>``; and, with
``--gap``, where the gap comes from (one policy on plants that differ from the sim in one respect each).

    python benchmarks/rig_training.py --out bench/rig --seeds 0 1 2          # resumable: a finished step is kept
    python benchmarks/rig_training.py --out bench/rig --gap --n 20
    python benchmarks/rig_training.py --out bench/rig --compensation-only --seeds 1 2   # path 3 alone, ~10 min a seed
Writes OUT/results.jsonl (one row per seed) and prints the table (mean ± std across seeds); OUT/gap.json with --gap.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from microbot.apps.rig.compare import compare_seed, compensate_seed, gap_rows, table


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--policy", default="zoo:chain_fast-s{seed}", help="the starting policy ({seed} is replaced)")
    p.add_argument("--gap", action="store_true", help="only the gap's sources, for the first seed's policy")
    p.add_argument("--n", type=int, default=20, help="--gap: episodes per plant")
    p.add_argument("--compensation-only", action="store_true",
                   help="only the delay compensation (its own evaluation before, sysid, the compensated one): "
                        "OUT/results_compensation.jsonl")
    p.add_argument("overrides", nargs="*", help="overrides of the rig recipe (e.g. ppo.total_frames=640)")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if a.gap:
        rows = gap_rows(a.policy.format(seed=a.seeds[0]), n=a.n)
        (a.out / "gap.json").write_text(json.dumps(rows, indent=1))
        return
    results = a.out / ("results_compensation.jsonl" if a.compensation_only else "results.jsonl")
    run = compensate_seed if a.compensation_only else compare_seed
    done = {json.loads(x)["seed"] for x in results.read_text().splitlines()} if results.is_file() else set()
    for seed in a.seeds:
        if seed not in done:
            row = run(a.out, seed, a.policy.format(seed=seed), a.overrides)
            with open(results, "a") as f:
                f.write(json.dumps(row) + "\n")
    rows = [json.loads(x) for x in results.read_text().splitlines()]
    print(table([r for r in rows if r["seed"] in a.seeds]))


if __name__ == "__main__":
    main()
