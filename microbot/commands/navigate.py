"""``microbot navigate RECIPE [--policy RUN|.pt|pid]``: plan and navigate a scene (static, or moving obstacles with
D* Lite replanning every step); ``--write-scenes`` regenerates the scenes' MJCF from their descriptions."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.navigate import SUMMARY_KEYS, navigate_recipe
from microbot.apps.navigate_dynamic import SUMMARY_KEYS as DYNAMIC_KEYS
from microbot.apps.navigate_dynamic import run_recipe
from microbot.errors import UserError
from microbot.jsonio import strict
from microbot.live_address import LIVE_HELP, from_cli
from microbot.planning.scene_mjcf import write_scenes
from microbot.recipes import DynamicNavConfig, load_navigation


def add_arguments(parser) -> None:
    parser.add_argument("recipe", nargs="?", help="recipes/navigation/<name> (e.g. nav_two_cylinders) or a .yaml path")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides of the navigation recipe")
    parser.add_argument("--policy", default="pid", help="a run folder, a checkpoint .pt, zoo:NAME, or pid (default)")
    parser.add_argument("--out", default=".", help="folder for <name>.json and <name>.mcap (default: here)")
    parser.add_argument("--no-replan", action="store_true", help="moving obstacles: follow the t = 0 plan only")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--live", metavar="[HOST:]PORT", help=LIVE_HELP)
    parser.add_argument("--write-scenes", action="store_true",
                        help="regenerate assets/scenes/*.xml from their .yaml descriptions (into --out if given)")


def run(args) -> int:
    if args.write_scenes:
        out = Path(args.out) if args.out != "." else None
        for p in write_scenes(out_dir=out):
            print(p)
        return 0
    if not args.recipe:
        raise UserError("a navigation recipe is needed (or --write-scenes)")
    cfg = load_navigation(args.recipe, args.overrides)
    live = from_cli(args.live)
    try:
        if isinstance(cfg, DynamicNavConfig):
            res = run_recipe(cfg, args.policy, Path(args.out), False if args.no_replan else None, args.device, live)
            keys = DYNAMIC_KEYS
        else:
            res, keys = navigate_recipe(cfg, args.policy, Path(args.out), args.device, live), SUMMARY_KEYS
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict({k: res[k] for k in (*keys, "live") if k in res}), indent=1))
    return 0
