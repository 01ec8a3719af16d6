"""``microbot follow TRAJECTORY [--policy RUN|.pt|pid]``: follow a trajectory recipe in sim, into a new folder
(printed first); JSON + MCAP. Arguments in ``microbot.commands.options.follow``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.follow import follow_recipe, outputs
from microbot.errors import UserError
from microbot.jsonio import strict
from microbot.live_address import from_cli
from microbot.recipes import load_trajectory
from microbot.runs import load_policy, output_dir, source_label
from microbot.task import resolve_device


def run(args) -> int:
    cfg = load_trajectory(args.trajectory, args.overrides)  # recipe, policy and device refused before the folder
    resolve_device(args.device)
    live = from_cli(args.live)
    policy = load_policy(args.policy, args.device)
    out = output_dir(f"follow-{cfg.name}", source_label(args.policy), Path(args.out) if args.out else None,
                     writes=outputs(cfg.name), overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    try:
        summary = follow_recipe(args.trajectory, policy, out, args.field_model, args.overrides, args.device,
                                live=live)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict({k: v for k, v in summary.items() if k not in ("error_um", "steps")}), indent=1))
    return 0
