"""``microbot train RECIPE [key=value ...]``: train a recipe or a chain, then evaluate the last stage (under
``torchrun``: on every rank, rank 0 writing). Prints the run folder first (``out: DIR``); arguments in
``microbot.commands.options.train``."""
from __future__ import annotations

from pathlib import Path

from microbot.apps.evaluation.evaluate import evaluate
from microbot.apps.rig.train import train_on_rig
from microbot.apps.rig_session import RigSpec
from microbot.apps.training.chain import train_chain
from microbot.apps.training.learners import train
from microbot.commands.options.rig_flags import rig_spec_kwargs
from microbot.live.address import from_cli
from microbot.live.session import LiveSession
from microbot.recipes import ChainConfig, load_recipe
from microbot.runs import distributed


def run(args) -> int:
    with distributed.session():  # several ranks under torchrun
        return _run(args)


def _announce(folder: Path) -> None:
    print(f"out: {folder}", flush=True)


def _um(value) -> str:
    """A distance in µm as printed (a spread of one episode is null: "-")."""
    return "-" if value is None else f"{value:.0f}"


def _run(args) -> int:
    cfg = load_recipe(args.recipe, args.overrides)
    live = from_cli(args.live) if distributed.is_main() else None
    spec = rig_spec_kwargs(args)
    if live is None or spec is not None:  # the rig's training log is served by its writer process: one each
        return _train_and_evaluate(args, cfg, spec, live)
    with LiveSession(live) as session:  # one server for the training (every stage) and its evaluation
        return _train_and_evaluate(args, cfg, spec, session)


def _train_and_evaluate(args, cfg, spec: dict | None, live) -> int:
    """Train (on the rig with ``spec``), then evaluate the last stage, ``live`` serving both (an address or the
    command's ``LiveSession``)."""
    target = Path(args.resume) if args.resume else (Path(args.run_dir) if args.run_dir else None)
    kwargs = {"run": target, "resume": bool(args.resume), "progress": not args.quiet, "overwrite": args.overwrite,
              "origin": {"recipe": args.recipe, "overrides": list(args.overrides)}, "on_run_dir": _announce,
              "live": live}
    if spec is not None:  # on the rig: evaluated there before and after (microbot.apps.rig.train)
        last = train_on_rig(cfg, RigSpec(**spec), evaluate=not args.no_eval, **kwargs)
        evaluate_after = True
    elif isinstance(cfg, ChainConfig):
        last, evaluate_after = train_chain(cfg, **kwargs)[-1], True
    else:
        last, evaluate_after = train(cfg, **kwargs), cfg.eval.after_train
    if not args.no_eval and evaluate_after:
        r = evaluate(last, record=True, live=live)  # the training's own evaluation: its record (gathered on rank 0)
        if distributed.is_main():
            where = " in the simulation" if spec is not None else ""
            print(f"eval{where}: final distance {_um(r['final_distance_um_mean'])} ± "
                  f"{_um(r['final_distance_um_std'])} µm (n={r['n']}); untrained "
                  f"{_um(r['untrained_final_distance_um_mean'])} µm")
    return 0
