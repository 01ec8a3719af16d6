"""``microbot replay``'s arguments and checks (see ``microbot.logging.replay``): every file must be MCAP, which is
read from its first 8 bytes before the MCAP readers are imported."""
from __future__ import annotations

import argparse

from microbot import preflight


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", help="MCAP file(s) of one run (segments in order)")
    parser.add_argument("--plots", metavar="DIR", help="write distance.png and currents.png into DIR")
    parser.add_argument("--world", type=int, default=None, help="world whose currents to plot (default: lowest)")
    parser.add_argument("--check", action="store_true",
                        help="also verify each file as Foxglove will use it (CRCs, indexes, schemas, frame chains; "
                             "needs jsonschema and mcap-protobuf-support)")


def check(args: argparse.Namespace) -> None:
    preflight.check_mcaps(args.files)
