"""``microbot follow``'s arguments and checks (see ``microbot.commands.follow``)."""
from __future__ import annotations

import argparse

from microbot import preflight
from microbot.commands.options.common import add_device, add_live, add_out, check_live, check_out_and_device


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trajectory", help="traj_spiral, traj_scurve, ... (recipes/trajectories) or a .yaml path")
    parser.add_argument("overrides", nargs="*", help="dotted key=value overrides of the trajectory recipe")
    parser.add_argument("--policy", default="pid", help="a run folder, a checkpoint .pt, zoo:NAME, or pid (default)")
    add_out(parser, "<trajectory>.json and <trajectory>.mcap")
    parser.add_argument("--field-model", default="paper",
                        help="the PID's world (a run uses its own; default: %(default)s)")
    add_device(parser)
    add_live(parser)


def check(args: argparse.Namespace) -> None:
    check_live(args)
    preflight.check_kind_recipe("trajectory", args.trajectory, args.overrides)
    preflight.check_source(args.policy)
    check_out_and_device(args)
