"""``microbot eval RUN [key=value ...]``: evaluate a run folder, checkpoint or zoo policy in sim, into a new folder
(printed first; the run's own record is never written). Arguments in ``microbot.commands.options.eval``."""
from __future__ import annotations

import json
from pathlib import Path

from microbot import config
from microbot.apps.evaluation.evaluate import OUTPUTS, check_fits, evaluate
from microbot.apps.rig.train import rig_evaluation
from microbot.apps.rig_session import RigSpec, guarded, open_rig_session
from microbot.commands.options.eval import RIG_EVAL_N
from microbot.commands.options.rig_flags import rig_spec_kwargs
from microbot.files.jsonio import strict, write_json
from microbot.live.address import from_cli
from microbot.recipes import TrainConfig
from microbot.runs import checkpoint_config, distributed, load_checkpoint, migrate_config, output_dir, source_label


def run(args) -> int:
    with distributed.session():  # several ranks under torchrun: the episodes split, rank 0 writing
        return _run(args)


def _run(args) -> int:
    if args.rig is not None:
        return _run_on_rig(args)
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


RIG_OUTPUTS = ("rig_eval.json", "rollouts/rig_eval.mcap")


def _run_on_rig(args) -> int:
    """The policy on a rig (``--rig``): ``eval.n`` episodes (default ``RIG_EVAL_N``) into a new ``rig-eval-*`` folder:
    rig_eval.json (true and tracked final errors, the tracker's error, rig time, the same targets in the sim) and
    the episodes' MCAP (what ``microbot sysid`` fits)."""
    ck = load_checkpoint(args.run)
    n = [] if any(o.startswith("eval.n=") for o in args.overrides) else [f"eval.n={RIG_EVAL_N}"]
    cfg = config.load(TrainConfig, migrate_config(ck["config"]), [*n, *args.overrides], where=str(args.run))
    out = output_dir("rig-eval", source_label(args.run), Path(args.out) if args.out else None, writes=RIG_OUTPUTS,
                     overwrite=args.overwrite)
    print(f"out: {out}", flush=True)
    spec = RigSpec(**rig_spec_kwargs(args))
    with open_rig_session(spec, field_model=cfg.env.field_model, seed=cfg.eval.seed) as session, \
            guarded(session, f"evaluating {args.run} on the rig"):
        result = rig_evaluation(args.run, session, cfg, mcap_path=out / "rollouts" / "rig_eval.mcap",
                                compensate=Path(args.compensate) if args.compensate else None)
    write_json(out / "rig_eval.json", {"rig": session.info, **result})
    print(json.dumps(strict({k: result[k] for k in ("final_true_um", "final_tracked_um", "sim_same_targets_um",
                                                    "rig_periods", "homing_periods")}), indent=1))
    return 0
