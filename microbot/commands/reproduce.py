"""``microbot reproduce --scale smoke|full|cpu [--out DIR]``: every paper item with the RL policy, side by side with
the paper, in ``DIR/report.md`` (figures in ``DIR/figures``, every rollout's MCAP in ``DIR/mcap``); resumable item
by item in the same ``DIR`` (default: a new folder under the logs root, printed first). Arguments, scales and run
names in ``microbot.commands.options.reproduce`` (``microbot reproduce --help``)."""
from __future__ import annotations

import sys
from pathlib import Path

from microbot.apps.reproduce.report import reproduce
from microbot.errors import UserError
from microbot.runs import distributed, zoo


def _zoo(arg: str | None) -> Path | None:
    if arg is None:
        return None
    return Path(arg) if arg else zoo.root()


def run(args) -> int:
    try:
        with distributed.session():  # torchrun: the runs train on every rank, then rank 0 runs the items
            report = reproduce(args.scale, Path(args.out) if args.out else None, args.only,
                               Path(args.runs) if args.runs else None, args.device, args.force,
                               log=lambda m: print(m, file=sys.stderr, flush=True), seeds=args.seeds,
                               zoo_dir=_zoo(args.zoo), on_out=lambda p: print(f"out: {p}", flush=True))
    except ValueError as e:
        raise UserError(str(e)) from None
    if report is not None:
        print(f"report: {report}")
    return 0
