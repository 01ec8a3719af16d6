"""``microbot reproduce``'s arguments and checks (see ``microbot.commands.reproduce``)."""
from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

from microbot.apps.reproduce.plan import KINDS, RUNS, SCALE_HELP, SCALES, refusal
from microbot.errors import UserError
from microbot.files import folders

EPILOG = ("scales:\n" + "\n".join(textwrap.fill(text, 100, initial_indent=f"  {name:<7}", subsequent_indent=" " * 9)
                                  for name, text in SCALE_HELP.items())
          + "\n\nruns (in OUT/runs or --runs DIR, one folder each, named <kind>-s<seed>, e.g. ours-s0):\n"
          + "\n".join(f"  {kind:<14} {what}" for kind, what in KINDS.items())
          + "\n\nitems and the runs they read:\n"
          + "\n".join(f"  {item:<17} {', '.join(k for k, _ in runs)}" for item, runs in RUNS.items()))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--scale", choices=list(SCALES), default="smoke",
                        help="smoke | full | cpu (below; default: %(default)s)")
    parser.add_argument("--only", nargs="+", metavar="ITEM", help=f"items to run, of: {', '.join(RUNS)}")
    parser.add_argument("--out", metavar="DIR", help="the reproduction's folder: report.md, items/, figures/, mcap/, "
                                                     "runs/; the same DIR resumes (default: a new "
                                                     "logs/reproduce-<scale>-<time>/, printed first)")
    parser.add_argument("--runs", metavar="DIR", help="trained runs <kind>-s<seed> to use (default: OUT/runs; missing "
                                                      "ones are trained where the scale allows)")
    parser.add_argument("--device", default="cpu", help="device for the evaluations (default: %(default)s)")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="S",
                        help="the seeds of the trained runs (default: the scale's: 0 1 2 at full, 0 otherwise)")
    parser.add_argument("--zoo", nargs="?", const="", metavar="DIR",
                        help="read the policies from the zoo (default: the packaged one; see `microbot policies`): "
                             "ours = chain_fast-s<seed> (else quickstart-s<seed>), paper = chain-s<seed>, ...; "
                             "trains nothing")
    parser.add_argument("--force", action="store_true", help="redo items that are done")


def check(args: argparse.Namespace) -> None:
    """The items, seeds and folders; at a scale that trains nothing, the runs the items read must be there."""
    unknown = sorted(set(args.only or []) - set(RUNS))
    if unknown:
        raise UserError(f"unknown item(s) {unknown}; choose from {', '.join(RUNS)}")
    seeds = args.seeds
    if seeds is not None and (len(set(seeds)) != len(seeds) or min(seeds) < 0):
        raise UserError(f"seeds must be distinct whole numbers >= 0, got {seeds}")
    if args.zoo is not None and args.runs is not None:
        raise UserError("--zoo and --runs exclude each other: the policies come from one or the other")
    if args.runs is not None and not Path(args.runs).is_dir():
        raise UserError(f"--runs {args.runs}: no such folder")
    if args.out:
        folders.check_out(args.out)
    scale = SCALES[args.scale]
    if scale.trains == "never" and args.zoo is None:  # full on a GPU trains; whether there is one is asked later
        runs = Path(args.runs) if args.runs else (Path(args.out) / "runs" if args.out else None)
        why = refusal(scale.name, args.only or list(RUNS), seeds or list(scale.seeds), runs)
        if why:
            raise UserError(why)
