"""``microbot compare RUN``: the run's RL policy vs the paper's PID on the same starts and targets (Fig. 4a/4b)."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.compare import compare
from microbot.errors import UserError
from microbot.jsonio import strict


def add_arguments(parser) -> None:
    parser.add_argument("run", help="a run folder (logs/<run>), a checkpoint .pt, or zoo:NAME")
    parser.add_argument("--out", help="write compare.json and figures here (default: the run folder)")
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
    except ValueError as e:
        raise UserError(str(e)) from None
    brief = {name: {"rise_time_s": r["rise"][name]["rise_time_s_mean"],
                    "rise_fraction": r["rise"][name]["rise_fraction"],
                    "min_distance_um_mean": r["min_distance"][name]["mean_um"]} for name in r["controllers"]}
    print(json.dumps(strict(brief), indent=1))
    return 0
