"""``microbot compare``'s arguments and checks (see ``microbot.commands.compare``)."""
from __future__ import annotations

import argparse

from microbot import preflight
from microbot.commands.options.common import add_device, add_no_figures, add_out, add_seed, check_out_and_device
from microbot.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a run folder (or its checkpoints/), a checkpoint .pt, or zoo:NAME")
    add_out(parser, "compare.json, compare_rise.png and compare_min_distance.png")
    parser.add_argument("--n", type=int, default=10, help="episodes per test (paper: 10; default: %(default)s)")
    parser.add_argument("--distance-mm", type=float, default=4.0,
                        help="start-to-target distance of the rise-time test, mm (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=60,
                        help="control steps of a rise-time episode (default: %(default)s)")
    parser.add_argument("--random-steps", type=int, default=100,
                        help="control steps of a random-target episode (default: %(default)s)")
    add_seed(parser, 12345, "the starts and targets, the same for every controller")
    add_device(parser)
    add_no_figures(parser, "compare_rise.png and compare_min_distance.png")


def check(args: argparse.Namespace) -> None:
    if str(args.run) == "pid":
        raise UserError("compare needs a trained run or checkpoint (it compares it with the PID)")
    preflight.check_source(args.run)
    preflight.check_positive(n=args.n, distance_mm=args.distance_mm, steps=args.steps, random_steps=args.random_steps)
    check_out_and_device(args)
