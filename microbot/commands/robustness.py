"""``microbot robustness RUN``: a trained policy's mean final error against a parameter mismatch (JSON + PNG)."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.robustness import PARAMETERS, robustness_curve
from microbot.errors import UserError
from microbot.jsonio import strict


def add_arguments(parser) -> None:
    parser.add_argument("run", help="a run folder, a checkpoint .pt, or a zoo policy zoo:NAME")
    parser.add_argument("--params", nargs="+", default=list(PARAMETERS), help=f"of {', '.join(PARAMETERS)}")
    parser.add_argument("--factors", nargs="+", type=float, default=[0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5],
                        help="test value / nominal")
    parser.add_argument("--n", type=int, default=64, help="test worlds per point")
    parser.add_argument("--out", default=".", help="folder for robustness.json and robustness.png")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-figures", action="store_true")


def run(args) -> int:
    try:
        r = robustness_curve(args.run, args.params, args.factors, Path(args.out), n=args.n, device=args.device,
                             figures=not args.no_figures)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict(r), indent=1))
    return 0
