"""``microbot eval RUN [key=value ...]``: evaluate a run folder or checkpoint in sim."""
from __future__ import annotations

import json
from pathlib import Path

from microbot import config
from microbot.apps.evaluate import evaluate
from microbot.jsonio import strict
from microbot.live_address import LIVE_HELP, from_cli
from microbot.recipes import TrainConfig
from microbot.runs import checkpoint_config, distributed, load_checkpoint, migrate_config


def add_arguments(parser) -> None:
    parser.add_argument("run", help="a run folder (logs/<run>), a checkpoint .pt, or zoo:NAME")
    parser.add_argument("overrides", nargs="*", help="dotted overrides of the run's config, e.g. eval.n=500")
    parser.add_argument("--out", help="write eval.json and figures here (default: the run folder)")
    parser.add_argument("--device", help="cpu | cuda | cuda:N (default: the run's)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--live", metavar="[HOST:]PORT", help=LIVE_HELP)


def run(args) -> int:
    with distributed.session():  # several ranks under torchrun: the episodes split, rank 0 writing
        return _run(args)


def _run(args) -> int:
    live = from_cli(args.live) if distributed.is_main() else None
    ck = distributed.on_main(load_checkpoint, args.run)
    cfg = checkpoint_config(ck, args.run)
    if args.overrides:
        cfg = config.load(TrainConfig, migrate_config(ck["config"]), args.overrides, where=str(args.run))
    result = evaluate(args.run, cfg=cfg, out=Path(args.out) if args.out else None, device=args.device,
                      figures=not args.no_figures, live=live)
    brief = {k: v for k, v in result.items() if not k.startswith("heatmap_um") and k != "time_to_target"}
    if distributed.is_main():
        print(json.dumps(strict(brief), indent=1))
    return 0
