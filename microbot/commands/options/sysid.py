"""``microbot sysid``'s arguments and checks (see ``microbot.commands.sysid``)."""
from __future__ import annotations

import argparse

from microbot import preflight
from microbot.apps.choices import ANCHORS
from microbot.commands.options.common import add_out, check_out_and_device
from microbot.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="RUN_OR_MCAP", help="run folders, .mcap logs or .pt rollouts")
    parser.add_argument("--field-model", default="paper", help="field model name or YAML (default: %(default)s)")
    parser.add_argument("--anchor", default="net_weight", help=(f"the one absolute scale: {', '.join(ANCHORS)}, "
                        "optionally =VALUE (SI; default: %(default)s at the nominal MR's value)"))
    parser.add_argument("--control-period", type=float, default=0.05,
                        help="s, for .pt rollouts (default: %(default)s)")
    parser.add_argument("--spread", type=float, default=0.0,
                        help="± fraction of the randomize ranges (default: %(default)s)")
    add_out(parser, "sysid.yaml (a randomize: fragment) and sysid.json")


def check(args: argparse.Namespace) -> None:
    name, _, value = args.anchor.partition("=")
    if name not in ANCHORS:
        raise UserError(f"--anchor {args.anchor}: choose from {', '.join(ANCHORS)} (optionally =VALUE)")
    if value:
        try:
            float(value)
        except ValueError:
            raise UserError(f"--anchor {args.anchor}: {value!r} is not a number") from None
    preflight.check_rollout_inputs(args.inputs)
    check_out_and_device(args)
