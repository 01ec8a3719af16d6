"""``microbot eval RUN [key=value ...]``: evaluate a run folder, checkpoint or zoo policy in sim, into a new folder
(printed first; the run's own record is never written). Arguments in ``microbot.commands.options.eval``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot import config
from microbot.apps.evaluate import OUTPUTS, check_fits, evaluate
from microbot.jsonio import strict
from microbot.live_address import from_cli
from microbot.recipes import TrainConfig
from microbot.runs import checkpoint_config, distributed, load_checkpoint, migrate_config, output_dir, source_label


def run(args) -> int:
    with distributed.session():  # several ranks under torchrun: the episodes split, rank 0 writing
        return _run(args)


def _run(args) -> int:
    live = from_cli(args.live) if distributed.is_main() else None
    ck = distributed.on_main(load_checkpoint, args.run)
    cfg = checkpoint_config(ck, args.run)
    if args.overrides:
        cfg = config.load(TrainConfig, migrate_config(ck["config"]), args.overrides, where=str(args.run))
    check_fits(cfg, args.device)  # a device that is not here, or worlds that do not fit: refused before the folder
    out = distributed.on_main(output_dir, "eval", source_label(args.run), Path(args.out) if args.out else None,
                              writes=OUTPUTS, overwrite=args.overwrite)
    if distributed.is_main():
        print(f"out: {out}", flush=True)
    result = evaluate(args.run, cfg=cfg, out=out, device=args.device, figures=not args.no_figures, live=live)
    brief = {k: v for k, v in result.items() if k not in ("heatmap", "time_to_target")}
    if distributed.is_main():
        print(json.dumps(strict(brief), indent=1))
    return 0
