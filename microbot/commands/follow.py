"""``microbot follow TRAJECTORY [--policy RUN|.pt|pid]``: follow a trajectory recipe in sim; JSON + MCAP."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.follow import follow_recipe
from microbot.errors import UserError
from microbot.jsonio import strict
from microbot.live_address import LIVE_HELP, from_cli


def add_arguments(parser) -> None:
    parser.add_argument("trajectory", help="traj_spiral, traj_scurve, ... (recipes/trajectories) or a .yaml path")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides of the trajectory recipe")
    parser.add_argument("--policy", default="pid", help="a run folder, a checkpoint .pt, zoo:NAME, or pid (default)")
    parser.add_argument("--out", default=".", help="folder for <name>.json and <name>.mcap (default: here)")
    parser.add_argument("--field-model", default="paper", help="the PID's world (a run uses its own)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--live", metavar="[HOST:]PORT", help=LIVE_HELP)


def run(args) -> int:
    live = from_cli(args.live)
    try:
        summary = follow_recipe(args.trajectory, args.policy, Path(args.out), args.field_model, args.overrides,
                                args.device, live=live)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict({k: v for k, v in summary.items() if k not in ("error_um", "steps")}), indent=1))
    return 0
