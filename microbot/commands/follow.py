"""``microbot follow TRAJECTORY [--policy RUN|.pt|pid]``: follow a trajectory recipe in sim, into a new folder
(printed first); JSON + MCAP. Arguments in ``microbot.commands.options.follow``."""
from __future__ import annotations

import json

from microbot.apps.navigation.follow import follow_recipe, outputs
from microbot.commands.policy_run import open_policy_run
from microbot.errors import UserError
from microbot.files.jsonio import strict
from microbot.recipes import load_trajectory


def run(args) -> int:
    cfg = load_trajectory(args.trajectory, args.overrides)  # recipe, policy and device refused before the folder
    live, policy, out = open_policy_run(f"follow-{cfg.name}", args, outputs(cfg.name))
    try:
        summary = follow_recipe(args.trajectory, policy, out, args.field_model, args.overrides, args.device,
                                live=live)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict({k: v for k, v in summary.items() if k not in ("error_um", "steps")}), indent=1))
    return 0
