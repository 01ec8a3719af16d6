"""``microbot compare RUN``: the run's RL policy vs the paper's PID on the same starts and targets (Fig. 4a/4b), into
a new folder (printed first). Arguments in ``microbot.commands.options.compare``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.evaluation.compare import OUTPUTS, compare
from microbot.errors import UserError
from microbot.files.jsonio import strict
from microbot.runs import load_checkpoint, output_dir, source_label
from microbot.task import resolve_device


def run(args) -> int:
    load_checkpoint(args.run)  # refused before the folder is made
    resolve_device(args.device)
    out = output_dir("compare", source_label(args.run), Path(args.out) if args.out else None, writes=OUTPUTS,
                     overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    try:
        r = compare(args.run, out=out, n=args.n, distance=args.distance_mm * 1e-3, steps=args.steps,
                    random_steps=args.random_steps, seed=args.seed, device=args.device, figures=not args.no_figures)
    except ValueError as e:
        raise UserError(str(e)) from None
    brief = {name: {k: r["rise"][name][k] for k in ("rise_reached", "rise_time_s_mean", "half_time_s_mean")}
             | {"min_distance_um_mean": r["min_distance"][name]["mean_um"]} for name in r["controllers"]}
    print(json.dumps(strict({**brief, "ratios": r["ratios"]}), indent=1))
    return 0
