"""``microbot navigate RECIPE [--policy RUN|.pt|pid]``: plan and navigate a scene (static, or moving obstacles with
D* Lite replanning every step), into a new folder (printed first); ``--write-scenes`` regenerates the scenes' MJCF
from their descriptions. Arguments in ``microbot.commands.options.navigate``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.navigate import SUMMARY_KEYS, navigate_recipe, outputs
from microbot.apps.navigate_dynamic import SUMMARY_KEYS as DYNAMIC_KEYS
from microbot.apps.navigate_dynamic import run_recipe
from microbot.errors import UserError
from microbot.jsonio import strict
from microbot.live_address import from_cli
from microbot.planning.scene_mjcf import write_scenes
from microbot.recipes import DynamicNavConfig, load_navigation
from microbot.runs import load_policy, output_dir, source_label
from microbot.task import resolve_device


def run(args) -> int:
    if args.write_scenes:
        for p in write_scenes(out_dir=Path(args.out) if args.out else None):
            print(p)
        return 0
    cfg = load_navigation(args.recipe, args.overrides)  # recipe, policy and device refused before the folder
    resolve_device(args.device)
    live = from_cli(args.live)
    policy = load_policy(args.policy, args.device)
    out = output_dir(f"navigate-{cfg.name}", source_label(args.policy), Path(args.out) if args.out else None,
                     writes=outputs(cfg.name), overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    try:
        if isinstance(cfg, DynamicNavConfig):
            res = run_recipe(cfg, policy, out, False if args.no_replan else None, args.device, live)
            keys = DYNAMIC_KEYS
        else:
            res, keys = navigate_recipe(cfg, policy, out, args.device, live), SUMMARY_KEYS
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict({k: res[k] for k in (*keys, "live") if k in res}), indent=1))
    return 0
