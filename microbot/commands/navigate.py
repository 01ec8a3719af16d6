"""``microbot navigate RECIPE [--policy RUN|.pt|pid]``: plan and navigate a scene (static, or moving obstacles with
D* Lite replanning every step), into a new folder (printed first); ``--write-scenes`` regenerates the scenes' MJCF
from their descriptions. Arguments in ``microbot.commands.options.navigate``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot.apps.navigation.dynamic import SUMMARY_KEYS as DYNAMIC_KEYS
from microbot.apps.navigation.dynamic import run_recipe
from microbot.apps.navigation.static import SUMMARY_KEYS, navigate_recipe, outputs
from microbot.commands.policy_run import open_policy_run
from microbot.errors import UserError
from microbot.files.jsonio import strict
from microbot.planning.scene_mjcf import write_scenes
from microbot.recipes import DynamicNavConfig, load_navigation


def run(args) -> int:
    if args.write_scenes:
        for p in write_scenes(out_dir=Path(args.out) if args.out else None):
            print(p)
        return 0
    cfg = load_navigation(args.recipe, args.overrides)  # recipe, policy and device refused before the folder
    live, policy, out = open_policy_run(f"navigate-{cfg.name}", args, outputs(cfg.name))
    try:
        figures = not args.no_figures
        if isinstance(cfg, DynamicNavConfig):
            res = run_recipe(cfg, policy, out, False if args.no_replan else None, args.device, live, figures)
            keys = DYNAMIC_KEYS
        else:
            res, keys = navigate_recipe(cfg, policy, out, args.device, live, figures), SUMMARY_KEYS
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(strict({k: res[k] for k in (*keys, "live") if k in res}), indent=1))
    return 0
