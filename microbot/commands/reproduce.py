"""``microbot reproduce --scale smoke|full --out DIR``: every paper item with the RL policy, side by side with the
paper, in ``DIR/report.md`` (figures in ``DIR/figures``, every rollout's MCAP in ``DIR/mcap``); resumable item by
item."""
from __future__ import annotations

import sys
from pathlib import Path

from microbot.apps.repro_base import SCALES
from microbot.apps.repro_items import ITEMS
from microbot.apps.reproduce import reproduce
from microbot.errors import UserError
from microbot.runs import distributed, zoo


def add_arguments(parser) -> None:
    parser.add_argument("--scale", choices=list(SCALES), default="smoke",
                        help="smoke: tiny, minutes on 2 CPU cores; full: sized for one H100 (default: smoke)")
    parser.add_argument("--only", nargs="+", metavar="ITEM", help=f"items to run, of: {', '.join(ITEMS)}")
    parser.add_argument("--out", default="reproduction", help="output folder (default: ./reproduction)")
    parser.add_argument("--runs", help="trained runs <kind>-s<seed> to use (default: OUT/runs; missing ones are "
                                       "trained where the scale allows)")
    parser.add_argument("--device", default="cpu", help="device for the evaluations (default: cpu)")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="S",
                        help="the seeds of the trained runs (default: the scale's: 0 1 2 at full, 0 otherwise)")
    parser.add_argument("--zoo", nargs="?", const="", metavar="DIR",
                        help="read the policies from the zoo (default: the packaged one; see `microbot policies`): "
                             "ours = chain_fast-s<seed> (else quickstart-s<seed>), paper = chain-s<seed>, ...; "
                             "trains nothing")
    parser.add_argument("--force", action="store_true", help="redo items that are done")


def _zoo(arg: str | None) -> Path | None:
    if arg is None:
        return None
    return Path(arg) if arg else zoo.root()


def run(args) -> int:
    try:
        with distributed.session():  # torchrun: the runs train on every rank, then rank 0 runs the items
            report = reproduce(args.scale, Path(args.out), args.only, Path(args.runs) if args.runs else None,
                               args.device, args.force, log=lambda m: print(m, file=sys.stderr, flush=True),
                               seeds=args.seeds, zoo_dir=_zoo(args.zoo))
    except ValueError as e:
        raise UserError(str(e)) from None
    if report is not None:
        print(f"report: {report}")
    return 0
