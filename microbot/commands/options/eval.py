"""``microbot eval``'s arguments and checks (see ``microbot.commands.eval``)."""
from __future__ import annotations

import argparse
import json
import math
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
# what a sysid fit must rest on to compensate with (--compensate): the usable transitions it fitted (``samples``) and
# its velocity residual relative to the RMS speed (``residual_rel``). The fit that halved chain_fast's error on the
# realistic virtual rig came from 50 episodes (~1 000 transitions) at a 33 % residual (BENCHMARKS.md, session 10);
# one from 5 episodes (37 transitions, 35 %) made it 7x worse: its delay and gains are noise.
MIN_SYSID_TRANSITIONS = 200  # 10 episodes of 20 steps
MAX_SYSID_RESIDUAL = 0.5
SYSID_KEYS = ("alpha", "beta", "field_gain", "samples", "residual_rel")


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
        check_compensation(Path(args.compensate))
    preflight.check_source(args.run)
    preflight.check_run_overrides(args.run, args.overrides)
    check_out_and_device(args)


def check_compensation(path: Path) -> None:
    """``--compensate FILE``: a ``microbot sysid`` result (``sysid.json``) that rests on enough data to act on: at
    least ``MIN_SYSID_TRANSITIONS`` transitions fitted and a residual of at most ``MAX_SYSID_RESIDUAL`` of the RMS
    speed. A UserError (one line, exit 2) otherwise, before anything is written or the rig is touched."""
    where = f"--compensate {path}"
    if not path.is_file():
        raise UserError(f"{where}: no such file (microbot sysid writes sysid.json)")
    try:
        fit = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise UserError(f"{where}: not a microbot sysid result (not JSON: {e})") from None
    missing = [k for k in SYSID_KEYS if not isinstance(fit, dict) or k not in fit]
    if missing:
        raise UserError(f"{where}: not a microbot sysid result (no {', '.join(missing)}); microbot sysid writes "
                        "sysid.json")
    try:
        alpha, beta, n, rel = float(fit["alpha"]), float(fit["beta"]), int(fit["samples"]), float(fit["residual_rel"])
        gains = [float(g) for g in fit["field_gain"]]
        delay = float((fit.get("extra") or {}).get("latency_steps", 0.0))
    except (TypeError, ValueError):
        raise UserError(f"{where}: not a microbot sysid result (a value that is not a number)") from None
    if not all(math.isfinite(v) for v in (alpha, beta, rel, delay, *gains)) or not (alpha > 0 and beta < 0) \
            or not 0 <= delay <= 10:
        raise UserError(f"{where}: the fit is not physical (|m|/s = {alpha:.3g}, (B - W)/s = {beta:.3g}, delay "
                        f"{delay:g} periods)")
    if n < MIN_SYSID_TRANSITIONS:
        raise UserError(f"{where}: the fit rests on {n} transitions, fewer than the {MIN_SYSID_TRANSITIONS} it needs "
                        "to compensate with (its delay and gains would be noise): fit a longer log, e.g. the "
                        f"{RIG_EVAL_N} episodes of microbot eval POLICY --rig ...")
    if rel > MAX_SYSID_RESIDUAL:
        raise UserError(f"{where}: the fit's residual is {rel:.0%} of the RMS speed, above the "
                        f"{MAX_SYSID_RESIDUAL:.0%} it may have to compensate with (the model does not explain the "
                        "motion): fit a log with more excitation")
