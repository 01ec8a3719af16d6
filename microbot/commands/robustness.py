"""``microbot robustness RUN``: a trained policy's mean final error against a parameter mismatch (JSON + PNG), into
a new folder (printed first). Arguments in ``microbot.commands.options.robustness``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.evaluation.robustness import OUTPUTS, robustness_curve
from microbot.errors import UserError
from microbot.files.jsonio import strict
from microbot.runs import load_checkpoint, output_dir, source_label
from microbot.task import resolve_device


def run(args) -> int:
    load_checkpoint(args.run)  # refused before the folder is made
    resolve_device(args.device)
    out = output_dir("robustness", source_label(args.run), Path(args.out) if args.out else None, writes=OUTPUTS,
                     overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    try:
        r = robustness_curve(args.run, args.params, args.factors, out, n=args.n, device=args.device,
                             figures=not args.no_figures)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict(r), indent=1))
    return 0
