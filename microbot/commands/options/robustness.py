"""``microbot robustness``'s arguments and checks (see ``microbot.commands.robustness``)."""
from __future__ import annotations

import argparse

from microbot import preflight
from microbot.apps.choices import FACTORS, PARAMETERS
from microbot.commands.options.common import add_device, add_no_figures, add_out, check_out_and_device
from microbot.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a run folder (or its checkpoints/), a checkpoint .pt, or zoo:NAME")
    parser.add_argument("--params", nargs="+", default=list(PARAMETERS), choices=PARAMETERS, metavar="PARAM",
                        help=f"the parameters to put off nominal, of {', '.join(PARAMETERS)} (default: all)")
    parser.add_argument("--factors", nargs="+", type=float, default=list(FACTORS), metavar="F",
                        help="test value / nominal (default: %(default)s)")
    parser.add_argument("--n", type=int, default=64, help="test worlds per point (default: %(default)s)")
    add_out(parser, "robustness.json and robustness.png")
    add_device(parser)
    add_no_figures(parser, "robustness.png")


def check(args: argparse.Namespace) -> None:
    if str(args.run) == "pid":
        raise UserError("robustness needs a trained run or checkpoint")
    preflight.check_source(args.run)
    if any(not f >= 0 for f in args.factors):
        raise UserError(f"--factors must be >= 0, got {args.factors}")
    preflight.check_positive(n=args.n)
    check_out_and_device(args)
