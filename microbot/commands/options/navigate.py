"""``microbot navigate``'s arguments and checks (see ``microbot.commands.navigate``)."""
from __future__ import annotations

import argparse
from pathlib import Path

from microbot import preflight
from microbot.commands.options.common import (
    add_device,
    add_live,
    add_no_figures,
    add_out,
    check_live,
    check_out_and_device,
)
from microbot.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", nargs="?", help="recipes/navigation/<name> (e.g. nav_two_cylinders) or a .yaml path")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides of the navigation recipe")
    parser.add_argument("--policy", default="pid", help="a run folder, a checkpoint .pt, zoo:NAME, or pid (default)")
    add_out(parser, "<recipe>.json and <recipe>.mcap (with --write-scenes: the scenes' MJCF)")
    parser.add_argument("--no-replan", action="store_true", help="moving obstacles: follow the t = 0 plan only")
    add_device(parser)
    add_no_figures(parser, "<recipe>.png (the path and the MR's track over the scene)")
    parser.add_argument("--write-scenes", action="store_true",
                        help="regenerate assets/scenes/*.xml from their .yaml descriptions (into --out if given)")
    add_live(parser)


def check(args: argparse.Namespace) -> None:
    check_live(args)
    if args.write_scenes:
        if args.out and not Path(args.out).is_dir():
            raise UserError(f"--out {args.out}: no such folder (--write-scenes writes the scenes' MJCF into it)")
        return
    if not args.recipe:
        raise UserError("a navigation recipe is needed (or --write-scenes)")
    preflight.check_kind_recipe("navigation", args.recipe, args.overrides)
    preflight.check_source(args.policy)
    check_out_and_device(args)
