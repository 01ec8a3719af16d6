"""``microbot eval``'s arguments and checks (see ``microbot.commands.eval``)."""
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
from microbot.commands.options.rig_flags import add_rig_arguments, check_rig_arguments
from microbot.errors import UserError

RIG_EVAL_N = 50  # episodes on a rig unless eval.n is given: ~1 500 control periods, homing included


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a run folder (logs/<run>, or its checkpoints/), a checkpoint .pt, or zoo:NAME")
    parser.add_argument("overrides", nargs="*", help="dotted overrides of the run's config, e.g. eval.n=500")
    add_out(parser, "eval.json, the figures and rollouts/eval.mcap")
    add_device(parser, None)
    add_no_figures(parser, "heatmap_xy.png, time_to_target.png and distance_over_training.png")
    add_live(parser)
    add_rig_arguments(parser, "evaluating on the rig (held-out 4-mm episodes, homing before each; default "
                              f"eval.n={RIG_EVAL_N}): rig_eval.json and rollouts/rig_eval.mcap")
    parser.add_argument("--compensate", metavar="SYSID_JSON", help="--rig: predict the position the policy's command "
                                                                    "will meet over the loop delay `microbot sysid` "
                                                                    "fitted (its sysid.json): a Smith predictor")


def check(args: argparse.Namespace) -> None:
    """The run is there, the overrides name keys of a run's config, ``--out`` may take the results."""
    check_live(args)
    check_rig_arguments(args)
    if args.compensate is not None:
        if args.rig is None:
            raise UserError("--compensate needs --rig: it predicts over the rig's loop delay")
        preflight.check_compensation(Path(args.compensate))
    preflight.check_source(args.run)
    preflight.check_run_overrides(args.run, args.overrides)
    check_out_and_device(args)

